/* Assembles received bytes into lines with the protocol's framing rules. */
#ifndef LINE_READER_H
#define LINE_READER_H

#include <stddef.h>
#include <stdint.h>

#include "protocol.h"

typedef enum {
    LINE_READER_NONE = 0, /* byte consumed, no line finished */
    LINE_READER_LINE,     /* a line is ready in line/len (without '\n') */
    LINE_READER_DROPPED   /* a line was abandoned: too long or cut by a new '$' */
} LineReaderEvent;

typedef struct {
    uint8_t line[PROTOCOL_MAX_LINE];
    size_t len;
    int in_line;
    int discarding;
} LineReader;

void LineReader_Init(LineReader *reader);
LineReaderEvent LineReader_Push(LineReader *reader, uint8_t byte);

#endif
