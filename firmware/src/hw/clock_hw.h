/* System clock (RCC, flash wait states) and the SysTick time base. */
#ifndef CLOCK_HW_H
#define CLOCK_HW_H

#include <stdbool.h>
#include <stdint.h>

#include "stm32f4_regs.h"

#define CLOCK_HW_HSI_HZ 16000000u
#define CLOCK_HW_PLL_HCLK_HZ 168000000u

typedef struct {
    uint32_t hclk_hz;
    uint32_t pclk1_hz; /* APB1: USART2; the APB1 timers run at 2 x pclk1 */
} ClockHwRates;

/* 8 MHz HSE crystal -> PLL (M 8, N 336, P 2, Q 7) -> 168 MHz, APB1 /4, APB2 /2, 5 wait states.
 * Gives up after max_polls reads of a ready flag and returns false with the HSI 16 MHz rates. */
bool ClockHw_InitPll(StmRcc *rcc, StmFlash *flash, uint32_t max_polls, ClockHwRates *rates);

/* Clocks of GPIOA, GPIOB, TIM2, TIM5, USART2. */
void ClockHw_EnablePeripherals(StmRcc *rcc);

/* SysTick interrupt at tick_hz from the CPU clock; false when the reload does not fit 24 bits. */
bool ClockHw_InitSysTick(StmSysTick *systick, uint32_t hclk_hz, uint32_t tick_hz);

/* Microseconds elapsed in the current tick period, from the down-counting VAL. */
uint32_t ClockHw_SubTickUs(const StmSysTick *systick, uint32_t hclk_hz);

#endif
