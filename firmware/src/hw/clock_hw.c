#include "clock_hw.h"

static bool wait_set(volatile uint32_t *reg, uint32_t mask, uint32_t want, uint32_t max_polls)
{
    for (uint32_t i = 0; i < max_polls; i++) {
        if ((*reg & mask) == want) {
            return true;
        }
    }
    return false;
}

bool ClockHw_InitPll(StmRcc *rcc, StmFlash *flash, uint32_t max_polls, ClockHwRates *rates)
{
    rates->hclk_hz = CLOCK_HW_HSI_HZ;
    rates->pclk1_hz = CLOCK_HW_HSI_HZ;
    rcc->CR |= RCC_CR_HSEON;
    if (!wait_set(&rcc->CR, RCC_CR_HSERDY, RCC_CR_HSERDY, max_polls)) {
        return false;
    }
    /* PLLM 8 (bits 5:0), PLLN 336 (14:6), PLLP 2 -> 00 (17:16), source HSE, PLLQ 7 (27:24). */
    rcc->PLLCFGR = 8u | (336u << 6) | (0u << 16) | RCC_PLLCFGR_SRC_HSE | (7u << 24);
    rcc->CR |= RCC_CR_PLLON;
    if (!wait_set(&rcc->CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY, max_polls)) {
        return false;
    }
    flash->ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    const uint32_t cfgr_fields = (0x7u << 10) | (0x7u << 13) | 0x3u; /* PPRE1, PPRE2, SW */
    rcc->CFGR = (rcc->CFGR & ~cfgr_fields) | RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2 | RCC_CFGR_SW_PLL;
    if (!wait_set(&rcc->CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL, max_polls)) {
        return false;
    }
    rates->hclk_hz = CLOCK_HW_PLL_HCLK_HZ;
    rates->pclk1_hz = CLOCK_HW_PLL_HCLK_HZ / 4u;
    return true;
}

void ClockHw_EnablePeripherals(StmRcc *rcc)
{
    rcc->AHB1ENR |= RCC_AHB1ENR_GPIOAEN | RCC_AHB1ENR_GPIOBEN;
    rcc->APB1ENR |= RCC_APB1ENR_TIM2EN | RCC_APB1ENR_TIM5EN | RCC_APB1ENR_USART2EN;
}

bool ClockHw_InitSysTick(StmSysTick *systick, uint32_t hclk_hz, uint32_t tick_hz)
{
    if (tick_hz == 0u || hclk_hz / tick_hz == 0u || hclk_hz / tick_hz - 1u > SYSTICK_LOAD_MAX) {
        return false;
    }
    systick->CTRL = 0;
    systick->LOAD = hclk_hz / tick_hz - 1u;
    systick->VAL = 0;
    systick->CTRL = SYSTICK_CTRL_CLKSOURCE_CPU | SYSTICK_CTRL_TICKINT | SYSTICK_CTRL_ENABLE;
    return true;
}

uint32_t ClockHw_SubTickUs(const StmSysTick *systick, uint32_t hclk_hz)
{
    const uint32_t ticks_per_us = hclk_hz / 1000000u;
    const uint32_t load = systick->LOAD;
    const uint32_t val = systick->VAL;
    if (ticks_per_us == 0u || val > load) {
        return 0u;
    }
    return (load - val) / ticks_per_us;
}
