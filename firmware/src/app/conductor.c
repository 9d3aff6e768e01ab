#include "conductor.h"

#include <string.h>

#include "protocol.h"

#define LINE_CAPACITY (PROTOCOL_MAX_LINE + 1u)

void Conductor_Init(Conductor *conductor, const ConductorPorts *ports)
{
    memset(conductor, 0, sizeof *conductor);
    conductor->ports = *ports;
    Sampler_Init(&conductor->sampler);
    Counter_Init(&conductor->left, EncoderHw_Read(ports->left_tim));
    Counter_Init(&conductor->right, EncoderHw_Read(ports->right_tim));
    TxQueue_Init(&conductor->tx);
    LineReader_Init(&conductor->rx);
    conductor->pending_status = PROTOCOL_STATUS_BOOT;
}

void Conductor_OnTick(Conductor *conductor, uint64_t now_us)
{
    uint32_t flags = 0;
    const uint32_t rate = conductor->requested_rate;
    if (rate != 0u) {
        if (Sampler_SetRate(&conductor->sampler, rate)) {
            flags |= PROTOCOL_STATUS_RATE_CHANGED;
        }
        conductor->requested_rate = 0;
    }
    if (!Sampler_Tick(&conductor->sampler)) {
        if (flags != 0u) {
            conductor->pending_overrun |= flags; /* carry RATE_CHANGED to the next sample */
        }
        return;
    }
    const uint32_t seq = conductor->next_seq++;
    ConductorMailbox *mb = &conductor->mailbox;
    if (mb->full) {
        /* The main loop has not taken the last sample: this instant is lost, seq shows the gap. */
        conductor->pending_overrun |= flags | PROTOCOL_STATUS_SAMPLE_OVERRUN;
        conductor->stats.sample_overruns++;
        return;
    }
    mb->left_raw = EncoderHw_Read(conductor->ports.left_tim);
    mb->right_raw = EncoderHw_Read(conductor->ports.right_tim);
    mb->time_us = (uint32_t)(now_us & 0xFFFFFFFFu);
    mb->seq = seq;
    mb->flags = flags | conductor->pending_overrun;
    conductor->pending_overrun = 0;
    mb->full = 1; /* last: publishes the slot */
}

static void queue_line(Conductor *conductor, const char *line, size_t len)
{
    if (!TxQueue_Push(&conductor->tx, (const uint8_t *)line, len)) {
        conductor->stats.lines_dropped++;
        conductor->pending_status |= PROTOCOL_STATUS_TX_OVERFLOW;
    }
}

static void reply(Conductor *conductor, bool ok, const char *command, uint32_t value)
{
    char line[LINE_CAPACITY];
    size_t len = 0;
    if (Protocol_FormatReply(ok, command, value, line, sizeof line, &len) != PROTOCOL_OK) {
        conductor->stats.format_errors++;
        return;
    }
    queue_line(conductor, line, len);
}

static void handle_command(Conductor *conductor, const uint8_t *text, size_t len)
{
    ProtocolMessage msg;
    const ProtocolStatus st = Protocol_ParseLine(text, len, &msg);
    if (st != PROTOCOL_OK) {
        conductor->stats.bad_commands++;
        const uint32_t code = (st == PROTOCOL_BAD_CHECKSUM)   ? PROTOCOL_ERR_CHECKSUM
                              : (st == PROTOCOL_UNKNOWN_TYPE) ? PROTOCOL_ERR_UNKNOWN_COMMAND
                                                              : PROTOCOL_ERR_MALFORMED;
        reply(conductor, false, "?", code);
        return;
    }
    conductor->stats.commands++;
    switch (msg.type) {
    case PROTOCOL_MSG_PING:
        reply(conductor, true, "PING", PROTOCOL_VERSION);
        break;
    case PROTOCOL_MSG_RST:
        /* Take the motion up to now into the old count, then start from zero. */
        (void)Counter_Update(&conductor->left, EncoderHw_Read(conductor->ports.left_tim));
        (void)Counter_Update(&conductor->right, EncoderHw_Read(conductor->ports.right_tim));
        Counter_Reset(&conductor->left);
        Counter_Reset(&conductor->right);
        conductor->pending_status |= PROTOCOL_STATUS_COUNTS_RESET;
        reply(conductor, true, "RST", 0u);
        break;
    case PROTOCOL_MSG_RATE:
        if (msg.value < SAMPLER_RATE_MIN_HZ || msg.value > SAMPLER_RATE_MAX_HZ) {
            reply(conductor, false, "RATE", PROTOCOL_ERR_RANGE);
        } else {
            conductor->requested_rate = msg.value;
            reply(conductor, true, "RATE", msg.value);
        }
        break;
    case PROTOCOL_MSG_SAMPLE:
    case PROTOCOL_MSG_OK:
    case PROTOCOL_MSG_ERR:
    default:
        /* Board-to-host lines coming back (an echoing adapter): ignore, never answer. */
        conductor->stats.bad_commands++;
        break;
    }
}

static void send_sample(Conductor *conductor)
{
    ConductorMailbox *mb = &conductor->mailbox;
    ProtocolSample sample;
    sample.seq = mb->seq;
    sample.time_us = mb->time_us;
    const uint32_t left_raw = mb->left_raw;
    const uint32_t right_raw = mb->right_raw;
    const uint32_t flags = mb->flags;
    mb->full = 0; /* slot free for the next tick */

    sample.left = Counter_Wire(Counter_Update(&conductor->left, left_raw));
    sample.right = Counter_Wire(Counter_Update(&conductor->right, right_raw));
    sample.status = (uint8_t)((conductor->pending_status | flags) & 0xFFu);

    char line[LINE_CAPACITY];
    size_t len = 0;
    if (Protocol_FormatSample(&sample, line, sizeof line, &len) != PROTOCOL_OK) {
        conductor->stats.format_errors++;
        return;
    }
    const uint32_t dropped_before = conductor->stats.lines_dropped;
    queue_line(conductor, line, len);
    if (conductor->stats.lines_dropped == dropped_before) {
        conductor->pending_status = 0; /* delivered to the queue: the flags went with it */
        conductor->stats.samples_sent++;
    } else {
        conductor->pending_status |= flags; /* keep RATE_CHANGED / SAMPLE_OVERRUN for the next line */
    }
}

void Conductor_Poll(Conductor *conductor)
{
    uint8_t byte = 0;
    /* One byte each way per call: the main loop runs far faster than 11520 bytes/s. */
    if (UartHw_TryRead(conductor->ports.usart, &byte, &conductor->uart_errors)) {
        const LineReaderEvent ev = LineReader_Push(&conductor->rx, byte);
        if (ev == LINE_READER_LINE) {
            handle_command(conductor, conductor->rx.line, conductor->rx.len);
        } else if (ev == LINE_READER_DROPPED) {
            conductor->stats.bad_commands++;
            reply(conductor, false, "?", PROTOCOL_ERR_MALFORMED);
        }
    }
    if (conductor->mailbox.full) {
        send_sample(conductor);
    }
    if (UartHw_TxReady(conductor->ports.usart) && TxQueue_Pop(&conductor->tx, &byte)) {
        if (!UartHw_TryWrite(conductor->ports.usart, byte)) {
            conductor->stats.lines_dropped++; /* cannot happen after TxReady; counted if it does */
        }
    }
}
