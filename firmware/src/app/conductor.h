/* The conductor: connects the timers, the sampling schedule, the protocol and the UART. */
#ifndef CONDUCTOR_H
#define CONDUCTOR_H

#include <stdint.h>

#include "counter.h"
#include "encoder_hw.h"
#include "line_reader.h"
#include "sampler.h"
#include "tx_queue.h"
#include "uart_hw.h"

typedef struct {
    StmTim *left_tim;  /* TIM2 on the board */
    StmTim *right_tim; /* TIM5 on the board */
    StmUsart *usart;   /* USART2 on the board */
} ConductorPorts;

/* Written by Conductor_OnTick (interrupt), read by Conductor_Poll (main loop). */
typedef struct {
    volatile uint32_t full;
    volatile uint32_t seq;
    volatile uint32_t time_us;
    volatile uint32_t left_raw;
    volatile uint32_t right_raw;
    volatile uint32_t flags; /* PROTOCOL_STATUS_SAMPLE_OVERRUN, PROTOCOL_STATUS_RATE_CHANGED */
} ConductorMailbox;

typedef struct {
    uint32_t samples_sent;
    uint32_t lines_dropped;   /* TX queue full */
    uint32_t sample_overruns; /* a due sample found the mailbox still full */
    uint32_t commands;
    uint32_t bad_commands;
    uint32_t format_errors;
} ConductorStats;

typedef struct {
    ConductorPorts ports;
    Sampler sampler;
    Counter left;
    Counter right;
    TxQueue tx;
    LineReader rx;
    UartHwErrors uart_errors;
    ConductorMailbox mailbox;
    uint32_t next_seq;             /* interrupt side */
    volatile uint32_t pending_overrun; /* interrupt side */
    volatile uint32_t requested_rate;  /* main loop -> interrupt; 0 = none */
    uint32_t pending_status;       /* main loop: bits for the next line that gets queued */
    ConductorStats stats;
} Conductor;

/* ports must already be configured (EncoderHw_Init, UartHw_Init). */
void Conductor_Init(Conductor *conductor, const ConductorPorts *ports);

/* From the 1 kHz SysTick interrupt: latch both counts and the time when a sample is due. */
void Conductor_OnTick(Conductor *conductor, uint64_t now_us);

/* From the main loop: commands in, sample lines formatted, one byte out to the UART. */
void Conductor_Poll(Conductor *conductor);

#endif
