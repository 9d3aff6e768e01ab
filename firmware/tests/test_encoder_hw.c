/* The encoder hardware layer against a timer register block in RAM. */
#include "check.h"
#include "encoder_hw.h"

int main(void)
{
    StmTim tim;
    memset(&tim, 0xA5, sizeof tim); /* reset values do not matter: every used bit is written */
    tim.CCER = 0xFFFFFFFFu;
    CHECK(EncoderHw_Init(&tim, ENCODER_HW_FILTER_DEFAULT));
    CHECK_EQ_INT(tim.SMCR & TIM_SMCR_SMS_MASK, 3);                  /* encoder mode 3: x4 */
    CHECK_EQ_INT(tim.CCMR1 & 0x3u, 1);                              /* CC1S: IC1 on TI1 */
    CHECK_EQ_INT((tim.CCMR1 >> 8) & 0x3u, 1);                       /* CC2S: IC2 on TI2 */
    CHECK_EQ_INT((tim.CCMR1 >> 4) & 0xFu, 3);                       /* IC1F */
    CHECK_EQ_INT((tim.CCMR1 >> 12) & 0xFu, 3);                      /* IC2F */
    CHECK_EQ_INT(tim.CCER & (TIM_CCER_CC1P | TIM_CCER_CC2P | TIM_CCER_CC1NP | TIM_CCER_CC2NP), 0);
    CHECK_EQ_INT(tim.ARR, 0xFFFFFFFFu);                             /* full 32-bit range */
    CHECK_EQ_INT(tim.PSC, 0);
    CHECK_EQ_INT(tim.CNT, 0);
    CHECK_EQ_INT(tim.EGR, TIM_EGR_UG);
    CHECK_EQ_INT(tim.CR1 & TIM_CR1_CEN, TIM_CR1_CEN);
    tim.CNT = 0xFFFFFFF0u;
    CHECK_EQ_INT(EncoderHw_Read(&tim), 0xFFFFFFF0u);

    StmTim untouched;
    memset(&untouched, 0, sizeof untouched);
    CHECK(!EncoderHw_Init(&untouched, 16u));
    CHECK_EQ_INT(untouched.CR1, 0);

    /* Register offsets from RM0090: a wrong struct layout would program the wrong registers. */
    CHECK_EQ_INT(offsetof(StmTim, SMCR), 0x08);
    CHECK_EQ_INT(offsetof(StmTim, CCMR1), 0x18);
    CHECK_EQ_INT(offsetof(StmTim, CCER), 0x20);
    CHECK_EQ_INT(offsetof(StmTim, CNT), 0x24);
    CHECK_EQ_INT(offsetof(StmTim, ARR), 0x2C);
    CHECK_EQ_INT(offsetof(StmTim, CCR), 0x34);
    CHECK_EQ_INT(offsetof(StmTim, OR), 0x50);
    return check_report("encoder_hw");
}
