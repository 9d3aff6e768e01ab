/* Firmware entry: set up the board, then run the conductor; SysTick drives the sampling. */
#include <stdint.h>

#include "board.h"
#include "clock_hw.h"
#include "conductor.h"

static Conductor conductor;
static volatile uint64_t tick_ms;
static volatile uint32_t running;
static uint32_t hclk_hz;

void SysTick_Handler(void);

void SysTick_Handler(void)
{
    tick_ms++;
    if (!running) {
        return;
    }
    Board_OnTick();
    const uint64_t now_us = tick_ms * 1000u + ClockHw_SubTickUs((const StmSysTick *)STM_SYSTICK_BASE, hclk_hz);
    Conductor_OnTick(&conductor, now_us);
}

int main(void)
{
    ConductorPorts ports;
    BoardInfo info;
    if (!Board_Init(&ports, &info)) {
        /* A peripheral refused its settings: nothing sensible can be sent; halt where a debugger sees it. */
        for (;;) {
        }
    }
    hclk_hz = info.hclk_hz;
    Conductor_Init(&conductor, &ports);
    running = 1;
    for (;;) {
        Conductor_Poll(&conductor);
    }
}
