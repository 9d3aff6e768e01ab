#include "check.h"
#include "clock_hw.h"

int main(void)
{
    StmRcc rcc;
    StmFlash flash;
    ClockHwRates rates;
    memset(&rcc, 0, sizeof rcc);
    memset(&flash, 0, sizeof flash);
    /* HSE never gets ready: give up, report the HSI rates, leave the PLL alone. */
    CHECK(!ClockHw_InitPll(&rcc, &flash, 100u, &rates));
    CHECK_EQ_INT(rates.hclk_hz, 16000000u);
    CHECK_EQ_INT(rcc.CR & RCC_CR_PLLON, 0);
    /* Ready flags preset: the PLL is programmed for 168 MHz from the 8 MHz crystal. */
    rcc.CR = RCC_CR_HSERDY | RCC_CR_PLLRDY;
    rcc.CFGR = RCC_CFGR_SWS_PLL;
    CHECK(ClockHw_InitPll(&rcc, &flash, 100u, &rates));
    const uint32_t m = rcc.PLLCFGR & 0x3Fu, n = (rcc.PLLCFGR >> 6) & 0x1FFu;
    const uint32_t p = 2u * (((rcc.PLLCFGR >> 16) & 0x3u) + 1u), q = (rcc.PLLCFGR >> 24) & 0xFu;
    CHECK_EQ_INT(8000000u / m * n / p, 168000000u);
    CHECK_EQ_INT(8000000u / m * n / q, 48000000u);
    CHECK(rcc.PLLCFGR & RCC_PLLCFGR_SRC_HSE);
    CHECK_EQ_INT(flash.ACR & 0x7u, 5);
    CHECK_EQ_INT(rates.pclk1_hz, 42000000u);
    CHECK_EQ_INT((rcc.CFGR >> 10) & 0x7u, 5); /* APB1 /4 */
    ClockHw_EnablePeripherals(&rcc);
    CHECK(rcc.APB1ENR & RCC_APB1ENR_TIM2EN && rcc.APB1ENR & RCC_APB1ENR_TIM5EN);
    CHECK(rcc.APB1ENR & RCC_APB1ENR_USART2EN);
    CHECK_EQ_INT(offsetof(StmRcc, AHB1ENR), 0x30);
    CHECK_EQ_INT(offsetof(StmRcc, APB1ENR), 0x40);

    StmSysTick st;
    memset(&st, 0, sizeof st);
    CHECK(ClockHw_InitSysTick(&st, 168000000u, 1000u));
    CHECK_EQ_INT(st.LOAD, 167999);
    CHECK_EQ_INT(st.CTRL, 0x7);
    st.VAL = 167999u - 168u * 250u;
    CHECK_EQ_INT(ClockHw_SubTickUs(&st, 168000000u), 250);
    CHECK(!ClockHw_InitSysTick(&st, 168000000u, 1u)); /* 168e6 does not fit 24 bits */
    return check_report("clock_hw");
}
