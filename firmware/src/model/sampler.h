/* Sampling schedule: decides on each 1 kHz tick whether a sample is due. */
#ifndef SAMPLER_H
#define SAMPLER_H

#include <stdbool.h>
#include <stdint.h>

#define SAMPLER_TICK_HZ 1000u
#define SAMPLER_RATE_MIN_HZ 1u
#define SAMPLER_RATE_MAX_HZ 200u
#define SAMPLER_RATE_DEFAULT_HZ 100u

typedef struct {
    uint32_t rate_hz;
    uint32_t accumulator; /* error accumulator: exact mean rate for any integer rate */
} Sampler;

void Sampler_Init(Sampler *sampler);

/* Returns false (and keeps the old rate) when rate_hz is outside 1..200. */
bool Sampler_SetRate(Sampler *sampler, uint32_t rate_hz);

/* Call once per tick; true when a sample is due on this tick. */
bool Sampler_Tick(Sampler *sampler);

#endif
