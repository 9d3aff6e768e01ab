/* The USART hardware layer against a register block in RAM. */
#include "check.h"
#include "uart_hw.h"

int main(void)
{
    StmUsart u;
    memset(&u, 0xFF, sizeof u);
    CHECK_EQ_INT(UartHw_Init(&u, 42000000u, 115200u), UART_HW_OK);
    CHECK_EQ_INT(u.BRR, 0x16D); /* RM0090 table 136: 42 MHz, 115200 -> 22.8125 = 0x16D */
    CHECK_EQ_INT(u.CR1, USART_CR1_UE | USART_CR1_TE | USART_CR1_RE);
    CHECK_EQ_INT(u.CR2 & USART_CR2_STOP_MASK, 0);
    CHECK_EQ_INT(u.CR3, 0);
    CHECK_EQ_INT(UartHw_Init(&u, 16000000u, 115200u), UART_HW_OK);
    CHECK_EQ_INT(u.BRR, 139); /* HSI fallback: 16 MHz / 115200 = 138.9 */
    CHECK_EQ_INT(UartHw_Init(&u, 42000000u, 0u), UART_HW_BAD_BAUD);
    CHECK_EQ_INT(UartHw_Init(&u, 1000000u, 115200u), UART_HW_BAD_BAUD);

    u.SR = 0;
    CHECK(!UartHw_TxReady(&u));
    CHECK(!UartHw_TryWrite(&u, 'x'));
    u.SR = USART_SR_TXE;
    u.DR = 0;
    CHECK(UartHw_TryWrite(&u, '$'));
    CHECK_EQ_INT(u.DR, '$');

    UartHwErrors errors = {0u, 0u};
    uint8_t byte = 0;
    u.SR = 0;
    CHECK(!UartHw_TryRead(&u, &byte, &errors));
    u.SR = USART_SR_RXNE;
    u.DR = 0x141u; /* only the low 8 bits are data */
    CHECK(UartHw_TryRead(&u, &byte, &errors));
    CHECK_EQ_INT(byte, 0x41);
    u.SR = USART_SR_RXNE | USART_SR_ORE | USART_SR_FE;
    CHECK(UartHw_TryRead(&u, &byte, &errors));
    CHECK_EQ_INT(errors.overruns, 1);
    CHECK_EQ_INT(errors.frame_errors, 1);
    u.SR = USART_SR_ORE; /* overrun without data: DR is read to clear it, no byte */
    CHECK(!UartHw_TryRead(&u, &byte, &errors));
    CHECK_EQ_INT(errors.overruns, 2);

    CHECK_EQ_INT(offsetof(StmUsart, DR), 0x04);
    CHECK_EQ_INT(offsetof(StmUsart, BRR), 0x08);
    CHECK_EQ_INT(offsetof(StmUsart, CR1), 0x0C);
    return check_report("uart_hw");
}
