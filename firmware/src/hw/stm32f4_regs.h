/* Minimal STM32F405/407 register map, from the RM0090 reference manual (rev 19).
 * Only the blocks and bits this firmware uses. Each block is a struct laid out as in the
 * manual, so the hardware layer can be tested against a struct in host RAM. */
#ifndef STM32F4_REGS_H
#define STM32F4_REGS_H

#include <stdint.h>

#define REG volatile uint32_t

/* RCC, RM0090 section 7.3 */
typedef struct {
    REG CR;          /* 0x00 */
    REG PLLCFGR;     /* 0x04 */
    REG CFGR;        /* 0x08 */
    REG CIR;         /* 0x0C */
    REG AHB1RSTR;    /* 0x10 */
    REG AHB2RSTR;    /* 0x14 */
    REG AHB3RSTR;    /* 0x18 */
    REG reserved0;   /* 0x1C */
    REG APB1RSTR;    /* 0x20 */
    REG APB2RSTR;    /* 0x24 */
    REG reserved1[2];/* 0x28 */
    REG AHB1ENR;     /* 0x30 */
    REG AHB2ENR;     /* 0x34 */
    REG AHB3ENR;     /* 0x38 */
    REG reserved2;   /* 0x3C */
    REG APB1ENR;     /* 0x40 */
    REG APB2ENR;     /* 0x44 */
} StmRcc;

#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_SRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL 0x2u
#define RCC_CFGR_SWS_MASK (0x3u << 2)
#define RCC_CFGR_SWS_PLL (0x2u << 2)
#define RCC_CFGR_PPRE1_DIV4 (0x5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (0x4u << 13)
#define RCC_AHB1ENR_GPIOAEN (1u << 0)
#define RCC_AHB1ENR_GPIOBEN (1u << 1)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_TIM5EN (1u << 3)
#define RCC_APB1ENR_USART2EN (1u << 17)

/* Flash interface, RM0090 section 3.9 */
typedef struct {
    REG ACR; /* 0x00 */
} StmFlash;

#define FLASH_ACR_LATENCY_5WS 0x5u
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)

/* GPIO, RM0090 section 8.4 */
typedef struct {
    REG MODER;   /* 0x00 */
    REG OTYPER;  /* 0x04 */
    REG OSPEEDR; /* 0x08 */
    REG PUPDR;   /* 0x0C */
    REG IDR;     /* 0x10 */
    REG ODR;     /* 0x14 */
    REG BSRR;    /* 0x18 */
    REG LCKR;    /* 0x1C */
    REG AFR[2];  /* 0x20, 0x24 */
} StmGpio;

#define GPIO_MODE_AF 0x2u
#define GPIO_PULL_NONE 0x0u
#define GPIO_PULL_UP 0x1u

/* General-purpose timers TIM2..TIM5, RM0090 section 18.4 */
typedef struct {
    REG CR1;   /* 0x00 */
    REG CR2;   /* 0x04 */
    REG SMCR;  /* 0x08 */
    REG DIER;  /* 0x0C */
    REG SR;    /* 0x10 */
    REG EGR;   /* 0x14 */
    REG CCMR1; /* 0x18 */
    REG CCMR2; /* 0x1C */
    REG CCER;  /* 0x20 */
    REG CNT;   /* 0x24 */
    REG PSC;   /* 0x28 */
    REG ARR;   /* 0x2C */
    REG reserved0; /* 0x30 */
    REG CCR[4];    /* 0x34..0x40 */
    REG reserved1; /* 0x44 */
    REG DCR;   /* 0x48 */
    REG DMAR;  /* 0x4C */
    REG OR;    /* 0x50 */
} StmTim;

#define TIM_CR1_CEN (1u << 0)
#define TIM_SMCR_SMS_ENCODER3 0x3u /* count on both TI1 and TI2 edges: x4 */
#define TIM_SMCR_SMS_MASK 0x7u
#define TIM_CCMR1_CC1S_TI1 (0x1u << 0)
#define TIM_CCMR1_CC2S_TI2 (0x1u << 8)
#define TIM_CCMR1_IC1F_SHIFT 4u
#define TIM_CCMR1_IC2F_SHIFT 12u
#define TIM_CCER_CC1P (1u << 1)
#define TIM_CCER_CC2P (1u << 5)
#define TIM_CCER_CC1NP (1u << 3)
#define TIM_CCER_CC2NP (1u << 7)
#define TIM_EGR_UG (1u << 0)

/* USART, RM0090 section 30.6 */
typedef struct {
    REG SR;   /* 0x00 */
    REG DR;   /* 0x04 */
    REG BRR;  /* 0x08 */
    REG CR1;  /* 0x0C */
    REG CR2;  /* 0x10 */
    REG CR3;  /* 0x14 */
    REG GTPR; /* 0x18 */
} StmUsart;

#define USART_SR_PE (1u << 0)
#define USART_SR_FE (1u << 1)
#define USART_SR_NF (1u << 2)
#define USART_SR_ORE (1u << 3)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_M (1u << 12)
#define USART_CR1_UE (1u << 13)
#define USART_CR1_OVER8 (1u << 15)
#define USART_CR2_STOP_MASK (0x3u << 12)

/* SysTick, ARMv7-M architecture reference manual B3.3 */
typedef struct {
    REG CTRL;  /* 0x00 */
    REG LOAD;  /* 0x04 */
    REG VAL;   /* 0x08 */
    REG CALIB; /* 0x0C */
} StmSysTick;

#define SYSTICK_CTRL_ENABLE (1u << 0)
#define SYSTICK_CTRL_TICKINT (1u << 1)
#define SYSTICK_CTRL_CLKSOURCE_CPU (1u << 2)
#define SYSTICK_LOAD_MAX 0x00FFFFFFu

/* Base addresses, RM0090 section 2.3 table 1 (used by the board files only). */
#define STM_TIM2_BASE 0x40000000u
#define STM_TIM5_BASE 0x40000C00u
#define STM_USART2_BASE 0x40004400u
#define STM_GPIOA_BASE 0x40020000u
#define STM_GPIOB_BASE 0x40020400u
#define STM_RCC_BASE 0x40023800u
#define STM_FLASH_BASE 0x40023C00u
#define STM_SYSTICK_BASE 0xE000E010u

#endif
