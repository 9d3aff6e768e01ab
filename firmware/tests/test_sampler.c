#include "check.h"
#include "sampler.h"

static uint32_t samples_in(Sampler *s, uint32_t ticks, uint32_t *max_gap, uint32_t *min_gap)
{
    uint32_t n = 0, last = 0, first = 1;
    *max_gap = 0;
    *min_gap = 0xFFFFFFFFu;
    for (uint32_t t = 0; t < ticks; t++) {
        if (Sampler_Tick(s)) {
            if (!first) {
                const uint32_t gap = t - last;
                *max_gap = gap > *max_gap ? gap : *max_gap;
                *min_gap = gap < *min_gap ? gap : *min_gap;
            }
            first = 0;
            last = t;
            n++;
        }
    }
    return n;
}

int main(void)
{
    Sampler s;
    uint32_t max_gap, min_gap;
    Sampler_Init(&s);
    CHECK_EQ_INT(s.rate_hz, 100);
    CHECK(Sampler_Tick(&s)); /* first tick samples */
    Sampler_Init(&s);
    CHECK_EQ_INT(samples_in(&s, 10000u, &max_gap, &min_gap), 1000);
    CHECK_EQ_INT(max_gap, 10);
    CHECK_EQ_INT(min_gap, 10);

    /* A rate that does not divide 1000: exact mean, gaps of 6 or 7 ticks. */
    CHECK(Sampler_SetRate(&s, 150u));
    CHECK_EQ_INT(samples_in(&s, 10000u, &max_gap, &min_gap), 1500);
    CHECK(min_gap >= 6u && max_gap <= 7u);

    for (uint32_t rate = 1; rate <= 200u; rate++) {
        CHECK(Sampler_SetRate(&s, rate));
        CHECK_EQ_INT(samples_in(&s, 1000u, &max_gap, &min_gap), rate);
    }
    CHECK(!Sampler_SetRate(&s, 0u));
    CHECK(!Sampler_SetRate(&s, 201u));
    CHECK_EQ_INT(s.rate_hz, 200); /* unchanged by a refused rate */
    return check_report("sampler");
}
