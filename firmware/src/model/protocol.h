/* The encoder board's line protocol, version 1 (firmware/PROTOCOL.md). Pure C, no hardware. */
#ifndef PROTOCOL_H
#define PROTOCOL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define PROTOCOL_VERSION 1u
#define PROTOCOL_MAX_LINE 80u /* '$' to '\n' inclusive */
#define PROTOCOL_MAX_BODY_LINE (PROTOCOL_MAX_LINE - 2u)

#define PROTOCOL_STATUS_BOOT 0x01u
#define PROTOCOL_STATUS_COUNTS_RESET 0x02u
#define PROTOCOL_STATUS_TX_OVERFLOW 0x04u
#define PROTOCOL_STATUS_SAMPLE_OVERRUN 0x08u
#define PROTOCOL_STATUS_RATE_CHANGED 0x10u

#define PROTOCOL_ERR_CHECKSUM 1u
#define PROTOCOL_ERR_UNKNOWN_COMMAND 2u
#define PROTOCOL_ERR_RANGE 3u
#define PROTOCOL_ERR_MALFORMED 4u

/* Result of formatting or parsing; the names match the error names of PROTOCOL.md. */
typedef enum {
    PROTOCOL_OK = 0,
    PROTOCOL_NO_START,
    PROTOCOL_TRUNCATED,
    PROTOCOL_TOO_LONG,
    PROTOCOL_BAD_CHAR,
    PROTOCOL_NON_HEX,
    PROTOCOL_BAD_WIDTH,
    PROTOCOL_BAD_CHECKSUM,
    PROTOCOL_UNKNOWN_TYPE,
    PROTOCOL_FIELD_COUNT,
    PROTOCOL_BAD_NUMBER,
    PROTOCOL_BUFFER_TOO_SMALL /* formatting only: the output buffer cannot hold the line */
} ProtocolStatus;

typedef struct {
    uint32_t seq;
    uint32_t time_us;
    uint32_t left;  /* low 32 bits of the 64-bit count */
    uint32_t right;
    uint8_t status;
} ProtocolSample;

typedef enum {
    PROTOCOL_MSG_SAMPLE,
    PROTOCOL_MSG_OK,
    PROTOCOL_MSG_ERR,
    PROTOCOL_MSG_PING,
    PROTOCOL_MSG_RST,
    PROTOCOL_MSG_RATE
} ProtocolMsgType;

#define PROTOCOL_COMMAND_NAME_MAX 8u

typedef struct {
    ProtocolMsgType type;
    ProtocolSample sample;                     /* PROTOCOL_MSG_SAMPLE */
    char command[PROTOCOL_COMMAND_NAME_MAX];   /* OK / ERR: the command replied to */
    uint32_t value;                            /* OK value, ERR code, RATE rate */
} ProtocolMessage;

const char *Protocol_StatusName(ProtocolStatus status);

uint16_t Protocol_Crc16(const uint8_t *data, size_t len);

/* Write the sample line with "\r\n" (no NUL counted in *len; out is NUL-terminated). */
ProtocolStatus Protocol_FormatSample(const ProtocolSample *sample, char *out, size_t capacity, size_t *len);

/* Write "$OK,<command>,<value>" or "$ERR,<command>,<value>" with checksum and "\r\n". */
ProtocolStatus Protocol_FormatReply(bool ok, const char *command, uint32_t value, char *out, size_t capacity,
                                    size_t *len);

/* Decode one line without its '\n' (one trailing '\r' is allowed). */
ProtocolStatus Protocol_ParseLine(const uint8_t *line, size_t len, ProtocolMessage *msg);

#endif
