/* Extension of a free-running 32-bit quadrature counter to a 64-bit count. */
#ifndef COUNTER_H
#define COUNTER_H

#include <stdint.h>

typedef struct {
    uint32_t last_raw; /* timer CNT at the last update */
    int64_t count;     /* cumulative x4 counts since init or reset */
} Counter;

/* Start counting from the timer value raw; the count is 0. */
void Counter_Init(Counter *counter, uint32_t raw);

/* Take a new timer value and return the 64-bit count. Exact as long as the timer moves
 * less than 2^31 counts between two updates (at 20000 counts/rev: 107374 revolutions). */
int64_t Counter_Update(Counter *counter, uint32_t raw);

/* Set the count to 0 from the last timer value on. */
void Counter_Reset(Counter *counter);

int64_t Counter_Value(const Counter *counter);

/* The low 32 bits of a count as sent on the wire (two's complement). */
uint32_t Counter_Wire(int64_t count);

#endif
