/* STM32F4 Discovery (STM32F407VG, 8 MHz HSE crystal).
 * Left encoder  A/B: PA15 (TIM2_CH1), PB3 (TIM2_CH2), alternate function 1.
 * Right encoder A/B: PA0 (TIM5_CH1), PA1 (TIM5_CH2), alternate function 2
 *   (PA0 also carries the Discovery's user button: leave it unpressed).
 * USART2: PA2 TX, PA3 RX, alternate function 7, to the serial-to-TCP bridge. */
#include "board.h"

#include "clock_hw.h"
#include "encoder_hw.h"
#include "gpio_hw.h"
#include "uart_hw.h"

#define HSE_MAX_POLLS 200000u

#define RCC ((StmRcc *)STM_RCC_BASE)
#define FLASH ((StmFlash *)STM_FLASH_BASE)
#define GPIOA ((StmGpio *)STM_GPIOA_BASE)
#define GPIOB ((StmGpio *)STM_GPIOB_BASE)
#define TIM2 ((StmTim *)STM_TIM2_BASE)
#define TIM5 ((StmTim *)STM_TIM5_BASE)
#define USART2 ((StmUsart *)STM_USART2_BASE)
#define SYSTICK ((StmSysTick *)STM_SYSTICK_BASE)

bool Board_Init(ConductorPorts *ports, BoardInfo *info)
{
    ClockHwRates rates;
    info->clock_ok = ClockHw_InitPll(RCC, FLASH, HSE_MAX_POLLS, &rates); /* on failure: HSI rates */
    info->hclk_hz = rates.hclk_hz;
    ClockHw_EnablePeripherals(RCC);

    bool ok = GpioHw_SetAlternate(GPIOA, 15u, 1u, GPIO_PULL_UP);
    ok = ok && GpioHw_SetAlternate(GPIOB, 3u, 1u, GPIO_PULL_UP);
    ok = ok && GpioHw_SetAlternate(GPIOA, 0u, 2u, GPIO_PULL_UP);
    ok = ok && GpioHw_SetAlternate(GPIOA, 1u, 2u, GPIO_PULL_UP);
    ok = ok && GpioHw_SetAlternate(GPIOA, 2u, 7u, GPIO_PULL_NONE);
    ok = ok && GpioHw_SetAlternate(GPIOA, 3u, 7u, GPIO_PULL_UP);
    ok = ok && EncoderHw_Init(TIM2, ENCODER_HW_FILTER_DEFAULT);
    ok = ok && EncoderHw_Init(TIM5, ENCODER_HW_FILTER_DEFAULT);
    ok = ok && UartHw_Init(USART2, rates.pclk1_hz, BOARD_BAUD) == UART_HW_OK;
    ok = ok && ClockHw_InitSysTick(SYSTICK, rates.hclk_hz, SAMPLER_TICK_HZ);
    ports->left_tim = TIM2;
    ports->right_tim = TIM5;
    ports->usart = USART2;
    return ok;
}

void Board_OnTick(void)
{
}
