/* The C protocol code against the shared vectors (firmware/protocol/vectors.txt), which the
 * Python driver tests read too: decoding, error names, and byte-exact re-encoding. */
#include <stdlib.h>

#include "check.h"
#include "protocol.h"

#define MAX_TEXT 512

static int64_t signed32(uint32_t v)
{
    return (v & 0x80000000u) ? (int64_t)v - (int64_t)0x100000000 : (int64_t)v;
}

/* \xHH and \\ escapes of the LINE column; returns the byte count or -1 on a bad escape. */
static long unescape(const char *text, uint8_t *out, size_t capacity)
{
    size_t n = 0;
    for (size_t i = 0; text[i] != '\0'; n++) {
        if (n >= capacity) {
            return -1;
        }
        if (text[i] == '\\' && text[i + 1] == '\\') {
            out[n] = '\\';
            i += 2;
        } else if (text[i] == '\\' && text[i + 1] == 'x') {
            char hex[3] = {text[i + 2], text[i + 3], '\0'};
            char *end = NULL;
            const unsigned long v = strtoul(hex, &end, 16);
            if (end != hex + 2) {
                return -1;
            }
            out[n] = (uint8_t)v;
            i += 4;
        } else {
            out[n] = (uint8_t)text[i];
            i++;
        }
    }
    return (long)n;
}

/* The DECODED column's text for a message, as tests/drivers/encoder/test_vectors.py writes it. */
static int describe(const ProtocolMessage *m, char *out, size_t capacity)
{
    switch (m->type) {
    case PROTOCOL_MSG_SAMPLE:
        return snprintf(out, capacity, "E seq=%" PRIu32 " time_us=%" PRIu32 " left=%" PRId64 " right=%" PRId64
                        " status=%u", m->sample.seq, m->sample.time_us, signed32(m->sample.left),
                        signed32(m->sample.right), (unsigned)m->sample.status);
    case PROTOCOL_MSG_OK:
    case PROTOCOL_MSG_ERR:
        return snprintf(out, capacity, "%s command=%s value=%" PRIu32, m->type == PROTOCOL_MSG_OK ? "OK" : "ERR",
                        m->command, m->value);
    case PROTOCOL_MSG_PING:
        return snprintf(out, capacity, "PING");
    case PROTOCOL_MSG_RST:
        return snprintf(out, capacity, "RST");
    case PROTOCOL_MSG_RATE:
    default:
        return snprintf(out, capacity, "RATE rate=%" PRIu32, m->value);
    }
}

static void check_reencode(const ProtocolMessage *m, const uint8_t *line, size_t len, int number)
{
    char out[PROTOCOL_MAX_LINE + 1];
    size_t out_len = 0;
    ProtocolStatus st;
    if (m->type == PROTOCOL_MSG_SAMPLE) {
        st = Protocol_FormatSample(&m->sample, out, sizeof out, &out_len);
    } else if (m->type == PROTOCOL_MSG_OK || m->type == PROTOCOL_MSG_ERR) {
        st = Protocol_FormatReply(m->type == PROTOCOL_MSG_OK, m->command, m->value, out, sizeof out, &out_len);
    } else {
        return; /* commands are formatted by the host only */
    }
    CHECK_EQ_INT(st, PROTOCOL_OK);
    const int same = out_len == len + 2u && memcmp(out, line, len) == 0 && memcmp(out + len, "\r\n", 2) == 0;
    if (!same) {
        fprintf(stderr, "vectors.txt:%d: re-encoded as %s", number, out);
    }
    CHECK(same);
}

static int run_vectors(const char *path)
{
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        fprintf(stderr, "cannot open %s: pass the path of firmware/protocol/vectors.txt\n", path);
        return -1;
    }
    char text[MAX_TEXT];
    int number = 0, vectors = 0;
    while (fgets(text, sizeof text, f) != NULL) {
        number++;
        text[strcspn(text, "\r\n")] = '\0';
        if (text[0] == '\0' || text[0] == '#') {
            continue;
        }
        char *kind = text;
        char *line_text = strchr(kind, '\t');
        char *expected = line_text ? strchr(line_text + 1, '\t') : NULL;
        CHECK(expected != NULL);
        if (expected == NULL) {
            continue;
        }
        *line_text++ = '\0';
        *expected++ = '\0';
        uint8_t line[MAX_TEXT];
        const long len = unescape(line_text, line, sizeof line);
        CHECK(len >= 0);
        if (len < 0) {
            continue;
        }
        ProtocolMessage msg;
        const ProtocolStatus st = Protocol_ParseLine(line, (size_t)len, &msg);
        vectors++;
        if (strcmp(kind, "valid") == 0) {
            char got[MAX_TEXT];
            CHECK_EQ_STR(Protocol_StatusName(st), "ok");
            if (st == PROTOCOL_OK && describe(&msg, got, sizeof got) > 0) {
                if (strcmp(got, expected) != 0) {
                    fprintf(stderr, "vectors.txt:%d\n", number);
                }
                CHECK_EQ_STR(got, expected);
                check_reencode(&msg, line, (size_t)len, number);
            }
        } else {
            CHECK_EQ_STR(kind, "invalid");
            if (strcmp(Protocol_StatusName(st), expected) != 0) {
                fprintf(stderr, "vectors.txt:%d\n", number);
            }
            CHECK_EQ_STR(Protocol_StatusName(st), expected);
        }
    }
    CHECK(fclose(f) == 0);
    return vectors;
}

static void test_crc_check_value(void)
{
    CHECK_EQ_INT(Protocol_Crc16((const uint8_t *)"123456789", 9u), 0x29B1); /* CCITT-FALSE check */
}

static void test_format_refuses_small_buffers(void)
{
    const ProtocolSample s = {1u, 2u, 3u, 4u, 0u};
    char out[PROTOCOL_MAX_LINE + 1];
    size_t len = 0;
    CHECK_EQ_INT(Protocol_FormatSample(&s, out, sizeof out, &len), PROTOCOL_OK);
    CHECK_EQ_INT(len, 48);
    CHECK_EQ_INT(Protocol_FormatSample(&s, out, 48u, &len), PROTOCOL_BUFFER_TOO_SMALL);
    CHECK_EQ_INT(Protocol_FormatSample(&s, out, 40u, &len), PROTOCOL_BUFFER_TOO_SMALL);
    CHECK_EQ_INT(Protocol_FormatReply(true, "RATE", 100u, out, 10u, &len), PROTOCOL_BUFFER_TOO_SMALL);
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: test_protocol firmware/protocol/vectors.txt\n");
        return 2;
    }
    test_crc_check_value();
    test_format_refuses_small_buffers();
    const int n = run_vectors(argv[1]);
    CHECK(n >= 40);
    printf("protocol: %d shared vectors\n", n);
    return check_report("protocol");
}
