/* Reset handler and vector table of the STM32F405/407 (RM0090 table 61: 16 system + 82 IRQs). */
#include <stdint.h>

extern uint32_t _sidata; /* .data image in flash */
extern uint32_t _sdata;
extern uint32_t _edata;
extern uint32_t _sbss;
extern uint32_t _ebss;
extern uint32_t _estack;

int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void SysTick_Handler(void);

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)
#define SCB_VTOR (*(volatile uint32_t *)0xE000ED08u)

void Reset_Handler(void)
{
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata; dst++, src++) {
        *dst = *src;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss; dst++) {
        *dst = 0u;
    }
    SCB_VTOR = 0x08000000u;
    (void)main();
    for (;;) {
    }
}

void Default_Handler(void)
{
    for (;;) {
    }
}

#define NUM_IRQS 82u

typedef void (*Vector)(void);

#define IRQ_DEFAULTS_10                                                                                   \
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler, \
        Default_Handler, Default_Handler, Default_Handler, Default_Handler
#define IRQ_DEFAULTS_80                                                                                   \
    IRQ_DEFAULTS_10, IRQ_DEFAULTS_10, IRQ_DEFAULTS_10, IRQ_DEFAULTS_10, IRQ_DEFAULTS_10, IRQ_DEFAULTS_10, \
        IRQ_DEFAULTS_10, IRQ_DEFAULTS_10

__attribute__((section(".isr_vector"), used)) const Vector vector_table[16u + NUM_IRQS] = {
    [0] = (Vector)(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = Default_Handler,  /* NMI */
    [3] = Default_Handler,  /* HardFault */
    [4] = Default_Handler,  /* MemManage */
    [5] = Default_Handler,  /* BusFault */
    [6] = Default_Handler,  /* UsageFault */
    [11] = Default_Handler, /* SVCall */
    [12] = Default_Handler, /* DebugMonitor */
    [14] = Default_Handler, /* PendSV */
    [15] = SysTick_Handler,
    IRQ_DEFAULTS_80, Default_Handler, Default_Handler, /* IRQ 0..81 */
};
