/* Reset and the vector table of the STM32F103 (Cortex-M3): copy .data, clear .bss, run main. Only the
   handlers the board uses are set; every other exception stops in default_handler. */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void Reset_Handler(void);
void SysTick_Handler(void);
void USART1_IRQHandler(void);

static void default_handler(void) {
    for (;;) { }
}

void Reset_Handler(void) {
    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (uint32_t *dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    main();
    for (;;) { }
}

/* 16 core exceptions, then the 60 interrupts of the connectivity-line-less high-density part (RM0008 10.1.2) */
__attribute__((section(".isr_vector"), used)) static void (*const vectors[16 + 60])(void) = {
    [0] = (void (*)(void))(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = default_handler, /* NMI */
    [3] = default_handler, /* HardFault */
    [4] = default_handler, [5] = default_handler, [6] = default_handler,
    [11] = default_handler, [14] = default_handler,
    [15] = SysTick_Handler,
    [16 + 37] = USART1_IRQHandler,
};
