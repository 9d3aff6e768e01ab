#include "protocol.h"

#include <inttypes.h>
#include <stdio.h>
#include <string.h>

#define MAX_FIELDS 6u

static const char *const STATUS_NAMES[] = {
    "ok",          "no_start",     "truncated",    "too_long",    "bad_char",   "non_hex",
    "bad_width",   "bad_checksum", "unknown_type", "field_count", "bad_number", "buffer_too_small",
};

const char *Protocol_StatusName(ProtocolStatus status)
{
    if ((size_t)status >= sizeof STATUS_NAMES / sizeof STATUS_NAMES[0]) {
        return "unknown";
    }
    return STATUS_NAMES[status];
}

uint16_t Protocol_Crc16(const uint8_t *data, size_t len)
{
    uint16_t crc = 0xFFFFu;
    for (size_t i = 0; i < len; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (uint32_t bit = 0; bit < 8u; bit++) {
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

/* out holds "$<body>"; append "*CRC\r\n" over the body. */
static ProtocolStatus finish_line(char *out, size_t capacity, int body_end, size_t *len)
{
    if (body_end < 1 || (size_t)body_end >= capacity) {
        return PROTOCOL_BUFFER_TOO_SMALL;
    }
    const uint16_t crc = Protocol_Crc16((const uint8_t *)out + 1, (size_t)body_end - 1u);
    const int tail = snprintf(out + body_end, capacity - (size_t)body_end, "*%04X\r\n", (unsigned)crc);
    if (tail < 0 || (size_t)tail >= capacity - (size_t)body_end) {
        return PROTOCOL_BUFFER_TOO_SMALL;
    }
    *len = (size_t)body_end + (size_t)tail;
    return PROTOCOL_OK;
}

ProtocolStatus Protocol_FormatSample(const ProtocolSample *sample, char *out, size_t capacity, size_t *len)
{
    const int body_end = snprintf(out, capacity, "$E,%08" PRIX32 ",%08" PRIX32 ",%08" PRIX32 ",%08" PRIX32 ",%02X",
                                  sample->seq, sample->time_us, sample->left, sample->right,
                                  (unsigned)sample->status);
    return finish_line(out, capacity, body_end, len);
}

ProtocolStatus Protocol_FormatReply(bool ok, const char *command, uint32_t value, char *out, size_t capacity,
                                    size_t *len)
{
    const int body_end = snprintf(out, capacity, "$%s,%s,%" PRIu32, ok ? "OK" : "ERR", command, value);
    return finish_line(out, capacity, body_end, len);
}

/* -- parsing ------------------------------------------------------------------------------- */

typedef struct {
    const uint8_t *start;
    size_t len;
} Field;

static bool is_hex(uint8_t c)
{
    return (c >= '0' && c <= '9') || (c >= 'A' && c <= 'F');
}

static uint32_t hex_value(uint8_t c)
{
    return (c <= '9') ? (uint32_t)(c - '0') : (uint32_t)(c - 'A' + 10);
}

static bool field_is(const Field *f, const char *text)
{
    const size_t n = strlen(text);
    return f->len == n && memcmp(f->start, text, n) == 0;
}

static ProtocolStatus parse_hex(const Field *f, size_t width, uint32_t *value)
{
    if (f->len == 0u) {
        return PROTOCOL_NON_HEX;
    }
    for (size_t i = 0; i < f->len; i++) {
        if (!is_hex(f->start[i])) {
            return PROTOCOL_NON_HEX;
        }
    }
    if (f->len != width) {
        return PROTOCOL_BAD_WIDTH;
    }
    uint32_t v = 0;
    for (size_t i = 0; i < f->len; i++) {
        v = (v << 4) | hex_value(f->start[i]);
    }
    *value = v;
    return PROTOCOL_OK;
}

static ProtocolStatus parse_decimal(const Field *f, uint32_t *value)
{
    if (f->len == 0u || f->len > 10u) {
        return PROTOCOL_BAD_NUMBER;
    }
    uint64_t v = 0;
    for (size_t i = 0; i < f->len; i++) {
        const uint8_t c = f->start[i];
        if (c < '0' || c > '9') {
            return PROTOCOL_BAD_NUMBER;
        }
        v = v * 10u + (uint64_t)(c - '0');
    }
    if (v > 0xFFFFFFFFu) {
        return PROTOCOL_BAD_NUMBER;
    }
    *value = (uint32_t)v;
    return PROTOCOL_OK;
}

/* Checks the framing; on success body and body_len give the text between '$' and '*'. */
static ProtocolStatus check_frame(const uint8_t *line, size_t len, const uint8_t **body, size_t *body_len)
{
    if (len > PROTOCOL_MAX_BODY_LINE) {
        return PROTOCOL_TOO_LONG;
    }
    if (len == 0u || line[0] != '$') {
        return PROTOCOL_NO_START;
    }
    for (size_t i = 1; i < len; i++) {
        if (line[i] == '$') {
            return PROTOCOL_TRUNCATED;
        }
    }
    for (size_t i = 0; i < len; i++) {
        if (line[i] < 0x21u || line[i] > 0x7Eu) {
            return PROTOCOL_BAD_CHAR;
        }
    }
    const uint8_t *star = memchr(line, '*', len);
    if (star == NULL) {
        return PROTOCOL_TRUNCATED;
    }
    const size_t star_at = (size_t)(star - line);
    const Field crc_text = {star + 1, len - star_at - 1u};
    for (size_t i = 0; i < crc_text.len; i++) {
        if (!is_hex(crc_text.start[i])) {
            return PROTOCOL_NON_HEX;
        }
    }
    if (crc_text.len < 4u) {
        return PROTOCOL_TRUNCATED;
    }
    if (crc_text.len > 4u) {
        return PROTOCOL_BAD_WIDTH;
    }
    uint32_t crc = 0;
    const ProtocolStatus st = parse_hex(&crc_text, 4u, &crc);
    if (st != PROTOCOL_OK) {
        return st;
    }
    *body = line + 1;
    *body_len = star_at - 1u;
    if (crc != Protocol_Crc16(*body, *body_len)) {
        return PROTOCOL_BAD_CHECKSUM;
    }
    return PROTOCOL_OK;
}

/* Splits at ','; returns the number of fields, or MAX_FIELDS + 1 when there are more. */
static size_t split_fields(const uint8_t *body, size_t len, Field fields[MAX_FIELDS])
{
    size_t count = 0;
    size_t start = 0;
    for (size_t i = 0; i <= len; i++) {
        if (i == len || body[i] == ',') {
            if (count == MAX_FIELDS) {
                return MAX_FIELDS + 1u;
            }
            fields[count].start = body + start;
            fields[count].len = i - start;
            count++;
            start = i + 1u;
        }
    }
    return count;
}

static ProtocolStatus parse_sample(const Field fields[MAX_FIELDS], ProtocolSample *s)
{
    uint32_t status = 0;
    ProtocolStatus st = parse_hex(&fields[1], 8u, &s->seq);
    if (st == PROTOCOL_OK) {
        st = parse_hex(&fields[2], 8u, &s->time_us);
    }
    if (st == PROTOCOL_OK) {
        st = parse_hex(&fields[3], 8u, &s->left);
    }
    if (st == PROTOCOL_OK) {
        st = parse_hex(&fields[4], 8u, &s->right);
    }
    if (st == PROTOCOL_OK) {
        st = parse_hex(&fields[5], 2u, &status);
    }
    s->status = (uint8_t)status;
    return st;
}

typedef struct {
    const char *name;
    ProtocolMsgType type;
    size_t fields;
} LineType;

static const LineType LINE_TYPES[] = {
    {"E", PROTOCOL_MSG_SAMPLE, 6u}, {"OK", PROTOCOL_MSG_OK, 3u},   {"ERR", PROTOCOL_MSG_ERR, 3u},
    {"PING", PROTOCOL_MSG_PING, 1u}, {"RST", PROTOCOL_MSG_RST, 1u}, {"RATE", PROTOCOL_MSG_RATE, 2u},
};

static const char *const REPLY_COMMANDS[] = {"PING", "RST", "RATE", "?"};

ProtocolStatus Protocol_ParseLine(const uint8_t *line, size_t len, ProtocolMessage *msg)
{
    if (len > 0u && line[len - 1u] == '\r') {
        len--;
    }
    const uint8_t *body = NULL;
    size_t body_len = 0;
    const ProtocolStatus framed = check_frame(line, len, &body, &body_len);
    if (framed != PROTOCOL_OK) {
        return framed;
    }
    Field fields[MAX_FIELDS];
    const size_t count = split_fields(body, body_len, fields);
    const LineType *type = NULL;
    for (size_t i = 0; i < sizeof LINE_TYPES / sizeof LINE_TYPES[0]; i++) {
        if (field_is(&fields[0], LINE_TYPES[i].name)) {
            type = &LINE_TYPES[i];
        }
    }
    if (type == NULL) {
        return PROTOCOL_UNKNOWN_TYPE;
    }
    if (count != type->fields) {
        return PROTOCOL_FIELD_COUNT;
    }
    memset(msg, 0, sizeof *msg);
    msg->type = type->type;
    switch (type->type) {
    case PROTOCOL_MSG_SAMPLE:
        return parse_sample(fields, &msg->sample);
    case PROTOCOL_MSG_OK:
    case PROTOCOL_MSG_ERR: {
        bool known = false;
        for (size_t i = 0; i < sizeof REPLY_COMMANDS / sizeof REPLY_COMMANDS[0]; i++) {
            known = known || field_is(&fields[1], REPLY_COMMANDS[i]);
        }
        if (!known) {
            return PROTOCOL_UNKNOWN_TYPE;
        }
        memcpy(msg->command, fields[1].start, fields[1].len); /* at most 4 bytes, NUL from memset */
        return parse_decimal(&fields[2], &msg->value);
    }
    case PROTOCOL_MSG_RATE:
        return parse_decimal(&fields[1], &msg->value);
    case PROTOCOL_MSG_PING:
    case PROTOCOL_MSG_RST:
    default:
        return PROTOCOL_OK;
    }
}
