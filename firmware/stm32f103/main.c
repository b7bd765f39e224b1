/* The V2's board: STM32F103VET6 (Cortex-M3, 72 MHz from an 8 MHz crystal, thesis B.1.2), its XBee
 * on USART1.
 *
 * The hardware layer only: bytes from the XBee (RX interrupt, each with its millisecond) go to the
 * portable core (core/board.c), which says what the four motor bridges get; this file sets TIM2's
 * four PWM channels and the direction lines and sends the core's telemetry back. Pins (thesis
 * Figure B.4, Table B.1; README.md):
 *   PWM (INH):   M1..M4 on PA0..PA3, TIM2 CH1..CH4, 72 MHz / 4 / 1000 = 18 kHz, 1000 counts: the
 *                core's duty counts go to CCRx as they are
 *   IN1:         M1..M4 on PC0..PC3; the board's 74HC04 gives IN2 = not IN1 (B.1.3), so a stopped
 *                motor is a zero duty, whatever its direction line says
 *   XBee USART1: PA9 TX, PA10 RX at BLIMP_BAUD (115200, BD = 7)
 *   battery:     PC4 (ADC12_IN14) <- the 7.4 V pack (2S LiPo, thesis B.1.1) through 20k (to the pack) /
 *                10k (to ground): 8.4 V -> 2.8 V, against VDDA (3.3 V from the power conversion module,
 *                steady however the pack sags); every 100 ms */
#include <stdint.h>

#include "../core/board.h"
#include "regs.h"

#ifndef BLIMP_BAUD
#define BLIMP_BAUD 115200u
#endif
#ifndef BLIMP_LINK
#define BLIMP_LINK BB_API1
#endif
#ifndef BLIMP_FAMILY
#define BLIMP_FAMILY BB_DIGIMESH
#endif
#ifndef BLIMP_HOST64
#define BLIMP_HOST64 0x0ULL
#endif
#ifndef BLIMP_U_MAX
#define BLIMP_U_MAX 1000
#endif
#ifndef BLIMP_LINK_TIMEOUT_MS
#define BLIMP_LINK_TIMEOUT_MS 300
#endif
#ifndef BLIMP_BATTERY
#define BLIMP_BATTERY 1 /* the divider on PC4 is fitted (0: none, no battery section in the reports) */
#endif
#ifndef BLIMP_VDDA_MV
#define BLIMP_VDDA_MV 3300u
#endif
#define DIVIDER_TOTAL 30u /* kilohms, 20 + 10 */
#define DIVIDER_LOW 10u
#define BATTERY_PERIOD_MS 100u
#define CPU_HZ 72000000u
#define RX_SIZE 256u
#define TX_SIZE 256u

static volatile uint32_t ms;
static volatile uint8_t rx_byte[RX_SIZE];
static volatile uint32_t rx_ms[RX_SIZE];
static volatile uint32_t rx_head, rx_tail;
static uint8_t tx_buf[TX_SIZE];
static uint32_t tx_head, tx_tail;
static bb_board board;

void SysTick_Handler(void);
void USART1_IRQHandler(void);

void SysTick_Handler(void) { ms++; }

void USART1_IRQHandler(void) {
    uint32_t sr = USART1_SR;
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        uint8_t c = (uint8_t)USART1_DR; /* reading DR clears RXNE and an overrun */
        uint32_t next = (rx_head + 1u) % RX_SIZE;
        if (next != rx_tail) {
            rx_byte[rx_head] = c;
            rx_ms[rx_head] = ms;
            rx_head = next;
        }
    }
}

static void clock_72mhz(void) {
    RCC_CR |= RCC_CR_HSEON;
    while (!(RCC_CR & RCC_CR_HSERDY)) { }
    FLASH_ACR = FLASH_ACR_PRFTBE | FLASH_ACR_LATENCY2;
    RCC_CFGR = RCC_CFGR_PLLSRC_HSE | RCC_CFGR_PLLMUL9 | RCC_CFGR_PPRE1_DIV2; /* APB1 36 MHz, its timers 72 */
    RCC_CR |= RCC_CR_PLLON;
    while (!(RCC_CR & RCC_CR_PLLRDY)) { }
    RCC_CFGR |= RCC_CFGR_SW_PLL;
    while ((RCC_CFGR & RCC_CFGR_SWS_MASK) != RCC_CFGR_SWS_PLL) { }
}

static void init_hardware(void) {
    clock_72mhz();
    RCC_APB2ENR |= RCC_APB2ENR_IOPAEN | RCC_APB2ENR_IOPCEN | RCC_APB2ENR_USART1EN;
    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN;
    /* PA0..PA3 TIM2 outputs; PA9 USART1 TX, PA10 RX; PC0..PC3 direction outputs, low */
    GPIO_CRL(GPIOA_BASE) = (GPIO_CRL(GPIOA_BASE) & 0xFFFF0000u) | (GPIO_AF_PP_50MHZ * 0x1111u);
    GPIO_CRH(GPIOA_BASE) = (GPIO_CRH(GPIOA_BASE) & ~0x00000FF0u) | (GPIO_AF_PP_50MHZ << 4) | (GPIO_IN_FLOATING << 8);
    GPIO_BSRR(GPIOC_BASE) = 0x000F0000u;
    GPIO_CRL(GPIOC_BASE) = (GPIO_CRL(GPIOC_BASE) & 0xFFFF0000u) | (GPIO_OUT_PP_50MHZ * 0x1111u);
    /* TIM2: PWM mode 1 on its four channels, all at zero duty */
    TIM2_PSC = 3u;
    TIM2_ARR = BB_PWM_RESOLUTION - 1u;
    TIM2_CCMR1 = TIM_CCMR_PWM1_PRELOAD | (TIM_CCMR_PWM1_PRELOAD << 8);
    TIM2_CCMR2 = TIM_CCMR_PWM1_PRELOAD | (TIM_CCMR_PWM1_PRELOAD << 8);
    for (uint32_t ch = 0; ch < 4u; ch++) TIM2_CCR(ch) = 0u;
    TIM2_CCER = 0x1111u; /* CC1E..CC4E */
    TIM2_EGR = TIM_EGR_UG;
    TIM2_CR1 = TIM_CR1_ARPE | TIM_CR1_CEN;
    /* USART1 on APB2 (72 MHz), 8N1, RX interrupt */
    USART1_BRR = (CPU_HZ + BLIMP_BAUD / 2u) / BLIMP_BAUD;
    USART1_CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_ISER1 = 1u << (USART1_IRQ - 32u);
    /* ADC1: PC4 analog in (CRL nibble 4 = 0), clock 72 / 6 = 12 MHz, channel 14 sampled 239.5 cycles,
       started by software; calibrated once */
    RCC_CFGR |= RCC_CFGR_ADCPRE_DIV6;
    RCC_APB2ENR |= RCC_APB2ENR_ADC1EN;
    GPIO_CRL(GPIOC_BASE) &= ~0x000F0000u;
    ADC1_SMPR1 = 7u << 12;
    ADC1_SQR3 = 14u;
    ADC1_CR2 = ADC_CR2_ADON | ADC_CR2_EXTTRIG | ADC_CR2_EXTSEL_SWSTART;
    for (volatile uint32_t i = 0; i < 1000u; i++) { } /* t_stab, 1 us, before calibrating */
    ADC1_CR2 |= ADC_CR2_CAL;
    while (ADC1_CR2 & ADC_CR2_CAL) { }
    /* SysTick: the milliseconds */
    SYST_RVR = CPU_HZ / 1000u - 1u;
    SYST_CVR = 0u;
    SYST_CSR = 0x7u; /* processor clock, interrupt, enabled */
}

static void apply(const bb_drive d[4]) {
    for (uint32_t i = 0; i < 4u; i++) {
        TIM2_CCR(i) = d[i].counts;
        GPIO_BSRR(GPIOC_BASE) = d[i].in1 ? (1u << i) : (1u << (i + 16u));
    }
}

static void queue(const uint8_t *data, size_t n) {
    for (size_t i = 0; i < n && (tx_head + 1u) % TX_SIZE != tx_tail; i++) {
        tx_buf[tx_head] = data[i];
        tx_head = (tx_head + 1u) % TX_SIZE;
    }
}

/* A boot id that does not repeat: the backup-domain counter (BKP_DR1/DR2, kept across resets while VBAT
   is powered) mixed with the SRAM's power-up noise (a word of the part of RAM no startup code writes);
   with no backup battery the noise alone is left, so fit one (PROTOCOL.md 3.2). */
static uint32_t next_boot_id(void) {
    RCC_APB1ENR |= RCC_APB1ENR_PWREN | RCC_APB1ENR_BKPEN;
    PWR_CR |= PWR_CR_DBP; /* backup registers writable */
    uint32_t count = ((BKP_DR(1) & 0xFFFFu) | (BKP_DR(2) << 16)) + 1u;
    BKP_DR(1) = count & 0xFFFFu;
    BKP_DR(2) = count >> 16;
    extern uint32_t _ebss;
    uint32_t noise = 0;
    const volatile uint32_t *ram = &_ebss;
    for (int i = 0; i < 64; i++) noise = (noise << 5 | noise >> 27) ^ ram[i];
    return count ^ (noise & 0xFFFF0000u);
}

/* The battery: a conversion started every BATTERY_PERIOD_MS, its result in mV of the pack to the core. */
static void battery_step(uint32_t now, uint32_t *started, int *converting) {
    if (*converting && (ADC1_SR & ADC_SR_EOC)) {
        uint32_t raw = ADC1_DR & 0xFFFu; /* reading DR clears EOC */
        bb_battery_reading(&board, (uint16_t)(raw * BLIMP_VDDA_MV * DIVIDER_TOTAL / (4096u * DIVIDER_LOW)));
        *converting = 0;
    }
    if (*converting || (uint32_t)(now - *started) < BATTERY_PERIOD_MS) return;
    *started = now;
    ADC1_CR2 |= ADC_CR2_SWSTART;
    *converting = 1;
}

int main(void) {
    static bb_config config = {
        .link = BLIMP_LINK, .family = BLIMP_FAMILY, .u_max = BLIMP_U_MAX,
        .link_timeout_ms = BLIMP_LINK_TIMEOUT_MS, .telemetry_period_ms = 20, .telemetry = true,
        .host64 = BLIMP_HOST64, .host16 = 0xFFFE,
#ifdef BLIMP_KEY
        .auth = true, .key = {BLIMP_KEY},
#endif
    };
    config.boot_id = next_boot_id();
    bb_drive drives[4];
    uint8_t out[BB_OUTPUT_CAP * 2u];
    init_hardware();
    bb_init(&board, &config);
    uint32_t measured = 0;
    int converting = 0;
    for (;;) {
        while (rx_tail != rx_head) {
            bb_feed(&board, rx_ms[rx_tail], rx_byte[rx_tail]);
            rx_tail = (rx_tail + 1u) % RX_SIZE;
        }
        uint32_t now = ms;
        if (BLIMP_BATTERY) battery_step(now, &measured, &converting);
        bb_drives(&board, now, drives);
        apply(drives);
        queue(out, bb_take_output(&board, now, out, sizeof out));
        if (tx_tail != tx_head && (USART1_SR & USART_SR_TXE)) { /* one byte a pass: the loop never waits */
            USART1_DR = tx_buf[tx_tail];
            tx_tail = (tx_tail + 1u) % TX_SIZE;
        }
    }
}
