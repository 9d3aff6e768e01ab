/* QEMU netduinoplus2 (STM32F405): QEMU models USART2 but not RCC or encoder-mode timers, so the
 * clock stays as QEMU sets it (168 MHz) and the two encoders are timer register blocks in RAM
 * that a simulated wheel motion advances on every tick. Same conductor, protocol and UART code. */
#include "board.h"

#include "clock_hw.h"
#include "encoder_hw.h"
#include "uart_hw.h"

#define QEMU_HCLK_HZ 168000000u
#define QEMU_PCLK1_HZ 42000000u

#define USART2 ((StmUsart *)STM_USART2_BASE)
#define SYSTICK ((StmSysTick *)STM_SYSTICK_BASE)

static StmTim sim_left;
static StmTim sim_right;
static uint32_t sim_ms;

bool Board_Init(ConductorPorts *ports, BoardInfo *info)
{
    info->hclk_hz = QEMU_HCLK_HZ;
    info->clock_ok = true;
    bool ok = EncoderHw_Init(&sim_left, ENCODER_HW_FILTER_DEFAULT);
    ok = ok && EncoderHw_Init(&sim_right, ENCODER_HW_FILTER_DEFAULT);
    /* Start 2.5 s of motion before the 32-bit wrap, so the wrap is exercised in the first seconds. */
    sim_left.CNT = 0xFFFFFFFFu - 49999u;
    sim_right.CNT = 0u;
    ok = ok && UartHw_Init(USART2, QEMU_PCLK1_HZ, BOARD_BAUD) == UART_HW_OK;
    ok = ok && ClockHw_InitSysTick(SYSTICK, QEMU_HCLK_HZ, SAMPLER_TICK_HZ);
    ports->left_tim = &sim_left;
    ports->right_tim = &sim_right;
    ports->usart = USART2;
    return ok;
}

void Board_OnTick(void)
{
    /* Left wheel forward at 1 rev/s (20 counts/ms), right wheel backward at 0.5 rev/s. */
    sim_ms++;
    sim_left.CNT = sim_left.CNT + 20u;
    sim_right.CNT = sim_right.CNT - 10u;
}
