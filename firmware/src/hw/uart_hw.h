/* USART in polled mode, 8N1. */
#ifndef UART_HW_H
#define UART_HW_H

#include <stdbool.h>
#include <stdint.h>

#include "stm32f4_regs.h"

typedef enum {
    UART_HW_OK = 0,
    UART_HW_BAD_BAUD, /* baud 0, or BRR would not fit 16 bits / be below 16 */
} UartHwStatus;

typedef struct {
    uint32_t overruns;     /* ORE: a byte arrived before the last was read */
    uint32_t frame_errors; /* FE, NF or PE */
} UartHwErrors;

/* 8 data bits, no parity, 1 stop bit, oversampling by 16, TX and RX enabled. */
UartHwStatus UartHw_Init(StmUsart *usart, uint32_t pclk_hz, uint32_t baud);

/* True when the transmit data register can take a byte. */
bool UartHw_TxReady(const StmUsart *usart);

/* Writes one byte if the transmit register is empty; false when busy. */
bool UartHw_TryWrite(StmUsart *usart, uint8_t byte);

/* Reads one byte if one has arrived; counts line errors in errors. */
bool UartHw_TryRead(StmUsart *usart, uint8_t *byte, UartHwErrors *errors);

#endif
