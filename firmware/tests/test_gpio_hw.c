#include "check.h"
#include "gpio_hw.h"

int main(void)
{
    StmGpio g;
    memset(&g, 0, sizeof g);
    g.MODER = 0xFFFFFFFFu; /* all analog: AF must replace the two mode bits */
    CHECK(GpioHw_SetAlternate(&g, 15u, 1u, GPIO_PULL_UP));
    CHECK(GpioHw_SetAlternate(&g, 2u, 7u, GPIO_PULL_NONE));
    CHECK_EQ_INT((g.MODER >> 30) & 0x3u, GPIO_MODE_AF);
    CHECK_EQ_INT((g.MODER >> 4) & 0x3u, GPIO_MODE_AF);
    CHECK_EQ_INT((g.MODER >> 6) & 0x3u, 0x3u); /* pin 3 untouched */
    CHECK_EQ_INT((g.AFR[1] >> 28) & 0xFu, 1);  /* pin 15 in AFRH */
    CHECK_EQ_INT((g.AFR[0] >> 8) & 0xFu, 7);   /* pin 2 in AFRL */
    CHECK_EQ_INT((g.PUPDR >> 30) & 0x3u, GPIO_PULL_UP);
    CHECK(!GpioHw_SetAlternate(&g, 16u, 1u, GPIO_PULL_NONE));
    CHECK(!GpioHw_SetAlternate(&g, 1u, 16u, GPIO_PULL_NONE));
    CHECK(!GpioHw_SetAlternate(&g, 1u, 1u, 3u));
    CHECK_EQ_INT(offsetof(StmGpio, AFR), 0x20);
    return check_report("gpio_hw");
}
