#include "sampler.h"

void Sampler_Init(Sampler *sampler)
{
    sampler->rate_hz = SAMPLER_RATE_DEFAULT_HZ;
    /* Start one step short so that the first tick samples. */
    sampler->accumulator = SAMPLER_TICK_HZ - sampler->rate_hz;
}

bool Sampler_SetRate(Sampler *sampler, uint32_t rate_hz)
{
    if (rate_hz < SAMPLER_RATE_MIN_HZ || rate_hz > SAMPLER_RATE_MAX_HZ) {
        return false;
    }
    sampler->rate_hz = rate_hz;
    sampler->accumulator = SAMPLER_TICK_HZ - rate_hz;
    return true;
}

bool Sampler_Tick(Sampler *sampler)
{
    sampler->accumulator += sampler->rate_hz;
    if (sampler->accumulator >= SAMPLER_TICK_HZ) {
        sampler->accumulator -= SAMPLER_TICK_HZ;
        return true;
    }
    return false;
}
