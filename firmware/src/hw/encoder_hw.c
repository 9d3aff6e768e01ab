#include "encoder_hw.h"

bool EncoderHw_Init(StmTim *tim, uint32_t filter)
{
    if (filter > 15u) {
        return false;
    }
    tim->CR1 = 0;   /* stop while configuring */
    tim->SMCR = (tim->SMCR & ~TIM_SMCR_SMS_MASK) | TIM_SMCR_SMS_ENCODER3;
    tim->CCMR1 = TIM_CCMR1_CC1S_TI1 | TIM_CCMR1_CC2S_TI2 | (filter << TIM_CCMR1_IC1F_SHIFT) |
                 (filter << TIM_CCMR1_IC2F_SHIFT);
    /* Non-inverted inputs on both channels; CCxNP must stay 0 in encoder mode. */
    tim->CCER &= ~(TIM_CCER_CC1P | TIM_CCER_CC2P | TIM_CCER_CC1NP | TIM_CCER_CC2NP);
    tim->PSC = 0;
    tim->ARR = 0xFFFFFFFFu;
    tim->CNT = 0;
    tim->EGR = TIM_EGR_UG; /* load PSC and ARR */
    tim->CR1 = TIM_CR1_CEN;
    return true;
}

uint32_t EncoderHw_Read(const StmTim *tim)
{
    return tim->CNT;
}
