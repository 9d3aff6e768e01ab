#include "uart_hw.h"

UartHwStatus UartHw_Init(StmUsart *usart, uint32_t pclk_hz, uint32_t baud)
{
    if (baud == 0u) {
        return UART_HW_BAD_BAUD;
    }
    /* With OVER8 = 0, BRR = USARTDIV * 16 = pclk / baud (mantissa and 4-bit fraction), rounded. */
    const uint32_t brr = (pclk_hz + baud / 2u) / baud;
    if (brr < 16u || brr > 0xFFFFu) {
        return UART_HW_BAD_BAUD;
    }
    usart->CR1 = 0;
    usart->BRR = brr;
    usart->CR2 &= ~USART_CR2_STOP_MASK; /* 1 stop bit */
    usart->CR3 = 0;
    usart->CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE; /* M = 0: 8 bits, no parity */
    return UART_HW_OK;
}

bool UartHw_TxReady(const StmUsart *usart)
{
    return (usart->SR & USART_SR_TXE) != 0u;
}

bool UartHw_TryWrite(StmUsart *usart, uint8_t byte)
{
    if ((usart->SR & USART_SR_TXE) == 0u) {
        return false;
    }
    usart->DR = byte;
    return true;
}

bool UartHw_TryRead(StmUsart *usart, uint8_t *byte, UartHwErrors *errors)
{
    const uint32_t sr = usart->SR;
    if (sr & USART_SR_ORE) {
        errors->overruns++;
    }
    if (sr & (USART_SR_FE | USART_SR_NF | USART_SR_PE)) {
        errors->frame_errors++;
    }
    if ((sr & (USART_SR_RXNE | USART_SR_ORE)) == 0u) {
        return false;
    }
    /* Reading DR after SR clears RXNE and the error flags (RM0090 30.6.1). */
    *byte = (uint8_t)(usart->DR & 0xFFu);
    return (sr & USART_SR_RXNE) != 0u;
}
