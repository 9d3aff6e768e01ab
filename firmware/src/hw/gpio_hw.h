/* GPIO pins as alternate functions. */
#ifndef GPIO_HW_H
#define GPIO_HW_H

#include <stdbool.h>
#include <stdint.h>

#include "stm32f4_regs.h"

/* Pin 0..15 to alternate function af 0..15 with pull (GPIO_PULL_*); false when out of range. */
bool GpioHw_SetAlternate(StmGpio *gpio, uint32_t pin, uint32_t af, uint32_t pull);

#endif
