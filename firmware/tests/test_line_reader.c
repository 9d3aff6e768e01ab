#include "check.h"
#include "line_reader.h"

static LineReaderEvent push_all(LineReader *r, const char *text, int *lines, int *dropped)
{
    LineReaderEvent last = LINE_READER_NONE;
    for (size_t i = 0; text[i] != '\0'; i++) {
        last = LineReader_Push(r, (uint8_t)text[i]);
        *lines += last == LINE_READER_LINE;
        *dropped += last == LINE_READER_DROPPED;
    }
    return last;
}

int main(void)
{
    LineReader r;
    int lines = 0, dropped = 0;
    LineReader_Init(&r);
    CHECK_EQ_INT(push_all(&r, "noise\r\n$PING*6427\r\n", &lines, &dropped), LINE_READER_LINE);
    CHECK_EQ_INT(lines, 1);
    CHECK_EQ_INT(r.len, 11); /* "$PING*6427\r" */
    CHECK(memcmp(r.line, "$PING*6427\r", 11) == 0);

    /* A '$' inside a line drops it and starts the next one. */
    lines = dropped = 0;
    push_all(&r, "$RAT$RST*BDAF\n", &lines, &dropped);
    CHECK_EQ_INT(dropped, 1);
    CHECK_EQ_INT(lines, 1);
    CHECK(r.len == 9 && memcmp(r.line, "$RST*BDAF", 9) == 0);

    /* 79 bytes are kept; the 80th without '\n' drops the line, the rest is skipped to '\n'. */
    char long_line[120];
    memset(long_line, 'A', sizeof long_line);
    long_line[0] = '$';
    long_line[79] = '\n';
    long_line[80] = '\0';
    lines = dropped = 0;
    push_all(&r, long_line, &lines, &dropped);
    CHECK_EQ_INT(lines, 1);
    CHECK_EQ_INT(r.len, 79);
    long_line[79] = 'A';
    long_line[110] = '\n';
    long_line[111] = '\0';
    lines = dropped = 0;
    push_all(&r, long_line, &lines, &dropped);
    CHECK_EQ_INT(dropped, 1);
    CHECK_EQ_INT(lines, 0);
    lines = dropped = 0;
    push_all(&r, "$PING*6427\n", &lines, &dropped);
    CHECK_EQ_INT(lines, 1);
    return check_report("line_reader");
}
