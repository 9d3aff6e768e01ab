/* The conductor with the real model and hardware layer on timer and USART register blocks in RAM:
 * what a host would read from the board's UART, byte for byte. */
#include "check.h"
#include "conductor.h"
#include "protocol.h"

#define NO_BYTE 0x100u

static StmTim left_tim, right_tim;
static StmUsart usart;
static Conductor c;
static LineReader host_reader;
static ProtocolMessage received[400];
static size_t n_received;
static uint64_t now_us;
static int host_bad_lines;

/* Poll until the conductor has nothing more to send; decode what it sent. */
static void drain(void)
{
    for (int i = 0; i < 4000; i++) {
        usart.SR = USART_SR_TXE;
        usart.DR = NO_BYTE;
        Conductor_Poll(&c);
        if (usart.DR == NO_BYTE) {
            if (c.tx.head == c.tx.tail && !c.mailbox.full) {
                return;
            }
            continue;
        }
        const LineReaderEvent ev = LineReader_Push(&host_reader, (uint8_t)usart.DR);
        if (ev == LINE_READER_LINE && n_received < sizeof received / sizeof received[0]) {
            if (Protocol_ParseLine(host_reader.line, host_reader.len, &received[n_received]) == PROTOCOL_OK) {
                n_received++;
            } else {
                host_bad_lines++;
            }
        }
    }
}

static void tick(int32_t left_step, int32_t right_step)
{
    left_tim.CNT += (uint32_t)left_step;
    right_tim.CNT += (uint32_t)right_step;
    now_us += 1000u;
    Conductor_OnTick(&c, now_us);
}

static void run_ms(uint32_t ms, int32_t left_step, int32_t right_step)
{
    for (uint32_t i = 0; i < ms; i++) {
        tick(left_step, right_step);
        drain();
    }
}

/* The host sends a line: one byte per poll, with the transmitter busy so no byte goes out. */
static void send_command(const char *body)
{
    char line[PROTOCOL_MAX_LINE + 1];
    const int n = snprintf(line, sizeof line, "$%s*%04X\r\n", body,
                           (unsigned)Protocol_Crc16((const uint8_t *)body, strlen(body)));
    CHECK(n > 0 && (size_t)n < sizeof line);
    for (int i = 0; i < n; i++) {
        usart.SR = USART_SR_RXNE;
        usart.DR = (uint8_t)line[i];
        Conductor_Poll(&c);
    }
    usart.SR = USART_SR_TXE;
    drain();
}

static const ProtocolMessage *last_of(ProtocolMsgType type)
{
    for (size_t i = n_received; i > 0; i--) {
        if (received[i - 1].type == type) {
            return &received[i - 1];
        }
    }
    return NULL;
}

static size_t count_samples(size_t from)
{
    size_t n = 0;
    for (size_t i = from; i < n_received; i++) {
        n += received[i].type == PROTOCOL_MSG_SAMPLE;
    }
    return n;
}

static void test_streams_samples_at_100_hz_across_the_timer_wrap(void)
{
    memset(&left_tim, 0, sizeof left_tim);
    memset(&right_tim, 0, sizeof right_tim);
    CHECK(EncoderHw_Init(&left_tim, ENCODER_HW_FILTER_DEFAULT));
    CHECK(EncoderHw_Init(&right_tim, ENCODER_HW_FILTER_DEFAULT));
    CHECK_EQ_INT(UartHw_Init(&usart, 42000000u, 115200u), UART_HW_OK);
    left_tim.CNT = 0xFFFFFF00u; /* wraps after 86 ms */
    right_tim.CNT = 5u;
    const ConductorPorts ports = {&left_tim, &right_tim, &usart};
    Conductor_Init(&c, &ports);
    LineReader_Init(&host_reader);

    run_ms(1000u, 3, -2);
    CHECK_EQ_INT(n_received, 100);
    CHECK_EQ_INT(host_bad_lines, 0);
    int in_order = 1;
    for (size_t k = 0; k < n_received; k++) {
        const ProtocolSample *s = &received[k].sample;
        in_order = in_order && received[k].type == PROTOCOL_MSG_SAMPLE && s->seq == k;
        in_order = in_order && s->time_us == 1000u + 10000u * k;
        in_order = in_order && s->left == (uint32_t)(3 + 30 * (int64_t)k);
        in_order = in_order && s->right == (uint32_t)(-2 - 20 * (int64_t)k);
        in_order = in_order && s->status == (k == 0 ? PROTOCOL_STATUS_BOOT : 0u);
    }
    CHECK(in_order);
}

static void test_commands_get_replies_and_take_effect(void)
{
    size_t mark = n_received;
    send_command("PING");
    const ProtocolMessage *r = last_of(PROTOCOL_MSG_OK);
    CHECK(r != NULL && strcmp(r->command, "PING") == 0 && r->value == PROTOCOL_VERSION);

    send_command("RATE,50");
    r = last_of(PROTOCOL_MSG_OK);
    CHECK(r != NULL && strcmp(r->command, "RATE") == 0 && r->value == 50u);
    mark = n_received;
    run_ms(1000u, 1, 1);
    CHECK_EQ_INT(count_samples(mark), 50);
    CHECK(received[mark].sample.status & PROTOCOL_STATUS_RATE_CHANGED);
    CHECK_EQ_INT(received[mark + 1].sample.time_us - received[mark].sample.time_us, 20000);

    send_command("RATE,500");
    r = last_of(PROTOCOL_MSG_ERR);
    CHECK(r != NULL && strcmp(r->command, "RATE") == 0 && r->value == PROTOCOL_ERR_RANGE);
    send_command("JUMP");
    r = last_of(PROTOCOL_MSG_ERR);
    CHECK(r != NULL && strcmp(r->command, "?") == 0 && r->value == PROTOCOL_ERR_UNKNOWN_COMMAND);

    run_ms(7u, 100, 100); /* motion before the reset is folded into the old count */
    send_command("RST");
    r = last_of(PROTOCOL_MSG_OK);
    CHECK(r != NULL && strcmp(r->command, "RST") == 0);
    mark = n_received;
    run_ms(40u, 1, -1);
    const ProtocolSample *s = &received[mark].sample;
    CHECK(s->status & PROTOCOL_STATUS_COUNTS_RESET);
    CHECK(s->left < 40u && s->left > 0u);
    CHECK_EQ_INT(s->right, (uint32_t)(-(int32_t)s->left));
    CHECK_EQ_INT(received[mark + 1].sample.status, 0);
}

static void test_bad_checksum_is_answered_not_obeyed(void)
{
    const uint32_t rate = c.sampler.rate_hz;
    const char *line = "$RATE,10*0000\r\n";
    for (size_t i = 0; line[i] != '\0'; i++) {
        usart.SR = USART_SR_RXNE;
        usart.DR = (uint8_t)line[i];
        Conductor_Poll(&c);
    }
    drain();
    const ProtocolMessage *r = last_of(PROTOCOL_MSG_ERR);
    CHECK(r != NULL && strcmp(r->command, "?") == 0 && r->value == PROTOCOL_ERR_CHECKSUM);
    run_ms(100u, 0, 0);
    CHECK_EQ_INT(c.sampler.rate_hz, rate);
}

static void test_missed_samples_show_as_seq_gaps_with_status(void)
{
    send_command("RATE,100");
    run_ms(30u, 0, 0);
    const uint32_t seq_before = last_of(PROTOCOL_MSG_SAMPLE)->sample.seq;
    /* Main loop stalls for 50 ms: the mailbox stays full, four sampling instants are lost. */
    for (int i = 0; i < 50; i++) {
        tick(1, 1);
    }
    drain();
    run_ms(20u, 0, 0);
    size_t i = n_received;
    while (i > 0 && received[i - 1].sample.seq != seq_before) {
        i--;
    }
    CHECK(i + 1 < n_received);
    CHECK_EQ_INT(received[i].sample.seq, seq_before + 1u); /* the sample latched before the stall */
    CHECK_EQ_INT(received[i + 1].sample.seq, seq_before + 6u);
    CHECK(received[i + 1].sample.status & PROTOCOL_STATUS_SAMPLE_OVERRUN);
    CHECK_EQ_INT(c.stats.sample_overruns, 4);
}

static void test_full_transmit_queue_drops_whole_lines_and_says_so(void)
{
    const size_t mark = n_received;
    /* The UART never becomes ready for 200 ms: 20 lines do not fit the 512-byte queue. */
    for (int i = 0; i < 200; i++) {
        tick(0, 0);
        usart.SR = 0;
        Conductor_Poll(&c);
    }
    CHECK(c.stats.lines_dropped > 0u);
    run_ms(30u, 0, 0);
    CHECK_EQ_INT(host_bad_lines, 0); /* no half lines */
    int flagged = 0;
    for (size_t i = mark; i < n_received; i++) {
        flagged += (received[i].sample.status & PROTOCOL_STATUS_TX_OVERFLOW) != 0u;
    }
    CHECK_EQ_INT(flagged, 1);
}

int main(void)
{
    test_streams_samples_at_100_hz_across_the_timer_wrap();
    test_commands_get_replies_and_take_effect();
    test_bad_checksum_is_answered_not_obeyed();
    test_missed_samples_show_as_seq_gaps_with_status();
    test_full_transmit_queue_drops_whole_lines_and_says_so();
    return check_report("conductor");
}
