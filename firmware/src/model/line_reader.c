#include "line_reader.h"

void LineReader_Init(LineReader *reader)
{
    reader->len = 0;
    reader->in_line = 0;
    reader->discarding = 0;
}

LineReaderEvent LineReader_Push(LineReader *reader, uint8_t byte)
{
    if (byte == '$') {
        const LineReaderEvent ev = reader->in_line ? LINE_READER_DROPPED : LINE_READER_NONE;
        reader->line[0] = byte;
        reader->len = 1;
        reader->in_line = 1;
        reader->discarding = 0;
        return ev;
    }
    if (byte == '\n') {
        const LineReaderEvent ev = reader->in_line ? LINE_READER_LINE : LINE_READER_NONE;
        reader->in_line = 0;
        reader->discarding = 0;
        return ev;
    }
    if (!reader->in_line) {
        return LINE_READER_NONE; /* garbage between lines, or the rest of a too-long line */
    }
    if (reader->len >= PROTOCOL_MAX_LINE - 1u) {
        reader->in_line = 0;
        reader->discarding = 1;
        return LINE_READER_DROPPED;
    }
    reader->line[reader->len] = byte;
    reader->len++;
    return LINE_READER_NONE;
}
