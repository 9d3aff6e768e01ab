#include "gpio_hw.h"

bool GpioHw_SetAlternate(StmGpio *gpio, uint32_t pin, uint32_t af, uint32_t pull)
{
    if (pin > 15u || af > 15u || pull > GPIO_PULL_UP + 1u) {
        return false;
    }
    const uint32_t shift2 = pin * 2u;
    const uint32_t shift4 = (pin % 8u) * 4u;
    gpio->AFR[pin / 8u] = (gpio->AFR[pin / 8u] & ~(0xFu << shift4)) | (af << shift4);
    gpio->PUPDR = (gpio->PUPDR & ~(0x3u << shift2)) | (pull << shift2);
    gpio->MODER = (gpio->MODER & ~(0x3u << shift2)) | (GPIO_MODE_AF << shift2);
    return true;
}
