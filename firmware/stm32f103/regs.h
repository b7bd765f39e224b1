/* The few STM32F103 registers the V2 board uses (RM0008, the reference manual), written out here so
   the build needs no vendor download. */
#ifndef BLIMP_STM32F103_REGS_H
#define BLIMP_STM32F103_REGS_H

#include <stdint.h>

#define REG(addr) (*(volatile uint32_t *)(addr))

/* RCC (RM0008 7.3) */
#define RCC_BASE 0x40021000u
#define RCC_CR REG(RCC_BASE + 0x00u)
#define RCC_CFGR REG(RCC_BASE + 0x04u)
#define RCC_APB2ENR REG(RCC_BASE + 0x18u)
#define RCC_APB1ENR REG(RCC_BASE + 0x1Cu)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_CFGR_SW_PLL 0x2u
#define RCC_CFGR_SWS_MASK (0x3u << 2)
#define RCC_CFGR_SWS_PLL (0x2u << 2)
#define RCC_CFGR_PPRE1_DIV2 (0x4u << 8)
#define RCC_CFGR_PLLSRC_HSE (1u << 16)
#define RCC_CFGR_PLLMUL9 (0x7u << 18)
#define RCC_APB2ENR_IOPAEN (1u << 2)
#define RCC_APB2ENR_IOPCEN (1u << 4)
#define RCC_APB2ENR_USART1EN (1u << 14)
#define RCC_APB2ENR_ADC1EN (1u << 9)
#define RCC_CFGR_ADCPRE_DIV6 (0x2u << 14)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_BKPEN (1u << 27)
#define RCC_APB1ENR_PWREN (1u << 28)

/* PWR and the backup registers (RM0008 5.4, 6.4): 16-bit data registers kept while VBAT is powered */
#define PWR_CR REG(0x40007000u)
#define PWR_CR_DBP (1u << 8)
#define BKP_DR(n) REG(0x40006C00u + 4u * (uint32_t)(n)) /* DR1 at 0x04 */

/* ADC1 (RM0008 11.12) */
#define ADC1_BASE 0x40012400u
#define ADC1_SR REG(ADC1_BASE + 0x00u)
#define ADC1_CR2 REG(ADC1_BASE + 0x08u)
#define ADC1_SMPR1 REG(ADC1_BASE + 0x0Cu)
#define ADC1_SQR3 REG(ADC1_BASE + 0x34u)
#define ADC1_DR REG(ADC1_BASE + 0x4Cu)
#define ADC_SR_EOC (1u << 1)
#define ADC_CR2_ADON (1u << 0)
#define ADC_CR2_CAL (1u << 2)
#define ADC_CR2_EXTSEL_SWSTART (0x7u << 17)
#define ADC_CR2_EXTTRIG (1u << 20)
#define ADC_CR2_SWSTART (1u << 22)

/* Flash interface: two wait states at 72 MHz (RM0008 3.3.3) */
#define FLASH_ACR REG(0x40022000u)
#define FLASH_ACR_LATENCY2 0x2u
#define FLASH_ACR_PRFTBE (1u << 4)

/* GPIO (RM0008 9.2): four bits a pin, CNF[1:0] MODE[1:0] */
#define GPIOA_BASE 0x40010800u
#define GPIOC_BASE 0x40011000u
#define GPIO_CRL(base) REG((base) + 0x00u)
#define GPIO_CRH(base) REG((base) + 0x04u)
#define GPIO_BSRR(base) REG((base) + 0x10u)
#define GPIO_OUT_PP_50MHZ 0x3u   /* general-purpose push-pull */
#define GPIO_AF_PP_50MHZ 0xBu    /* alternate function push-pull */
#define GPIO_IN_FLOATING 0x4u

/* USART1 (RM0008 27.6) */
#define USART1_BASE 0x40013800u
#define USART1_SR REG(USART1_BASE + 0x00u)
#define USART1_DR REG(USART1_BASE + 0x04u)
#define USART1_BRR REG(USART1_BASE + 0x08u)
#define USART1_CR1 REG(USART1_BASE + 0x0Cu)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_SR_ORE (1u << 3)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_UE (1u << 13)

/* TIM2 (RM0008 15.4) */
#define TIM2_BASE 0x40000000u
#define TIM2_CR1 REG(TIM2_BASE + 0x00u)
#define TIM2_EGR REG(TIM2_BASE + 0x14u)
#define TIM2_CCMR1 REG(TIM2_BASE + 0x18u)
#define TIM2_CCMR2 REG(TIM2_BASE + 0x1Cu)
#define TIM2_CCER REG(TIM2_BASE + 0x20u)
#define TIM2_PSC REG(TIM2_BASE + 0x28u)
#define TIM2_ARR REG(TIM2_BASE + 0x2Cu)
#define TIM2_CCR(ch) REG(TIM2_BASE + 0x34u + 4u * (uint32_t)(ch)) /* ch 0..3: CCR1..CCR4 */
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_ARPE (1u << 7)
#define TIM_EGR_UG (1u << 0)
#define TIM_CCMR_PWM1_PRELOAD 0x68u /* OCxM = 110 (PWM mode 1), OCxPE */

/* Cortex-M3 core: SysTick and the NVIC (PM0056) */
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define NVIC_ISER1 REG(0xE000E104u)
#define USART1_IRQ 37u

#endif
