/* A general-purpose timer as a quadrature decoder (encoder mode 3, x4). */
#ifndef ENCODER_HW_H
#define ENCODER_HW_H

#include <stdbool.h>
#include <stdint.h>

#include "stm32f4_regs.h"

/* Input filter of TI1/TI2, RM0090 ICxF: 0..15; 3 = 8 samples at the timer clock. */
#define ENCODER_HW_FILTER_DEFAULT 3u

/* Configures and starts the timer; false when filter is out of range (timer untouched). */
bool EncoderHw_Init(StmTim *tim, uint32_t filter);

/* The free-running 32-bit count (TIM2 and TIM5 only are 32-bit timers). */
uint32_t EncoderHw_Read(const StmTim *tim);

#endif
