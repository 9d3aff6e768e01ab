/* What differs between the Discovery board and the QEMU machine: clocks, pins, encoders. */
#ifndef BOARD_H
#define BOARD_H

#include <stdbool.h>
#include <stdint.h>

#include "conductor.h"

#define BOARD_BAUD 115200u

typedef struct {
    uint32_t hclk_hz;
    bool clock_ok; /* false: the board runs on a fallback clock */
} BoardInfo;

/* Clocks, pins, timers and USART2; fills ports. False when a peripheral could not be set up. */
bool Board_Init(ConductorPorts *ports, BoardInfo *info);

/* Called from the SysTick interrupt before the conductor (the simulated encoders move here). */
void Board_OnTick(void);

#endif
