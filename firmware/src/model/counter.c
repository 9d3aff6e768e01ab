#include "counter.h"

void Counter_Init(Counter *counter, uint32_t raw)
{
    counter->last_raw = raw;
    counter->count = 0;
}

int64_t Counter_Update(Counter *counter, uint32_t raw)
{
    /* Unsigned subtraction is defined modulo 2^32; reinterpret it as a signed step. */
    const uint32_t step = raw - counter->last_raw;
    const int64_t delta = (step & 0x80000000u) ? (int64_t)step - (int64_t)0x100000000 : (int64_t)step;
    counter->last_raw = raw;
    counter->count += delta;
    return counter->count;
}

void Counter_Reset(Counter *counter)
{
    counter->count = 0;
}

int64_t Counter_Value(const Counter *counter)
{
    return counter->count;
}

uint32_t Counter_Wire(int64_t count)
{
    return (uint32_t)((uint64_t)count & 0xFFFFFFFFu);
}
