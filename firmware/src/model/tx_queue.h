/* Byte ring buffer between line formatting and the UART; whole lines or nothing. */
#ifndef TX_QUEUE_H
#define TX_QUEUE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define TX_QUEUE_SIZE 512u /* power of two: about 10 sample lines */

typedef struct {
    uint8_t data[TX_QUEUE_SIZE];
    uint32_t head; /* next write */
    uint32_t tail; /* next read */
} TxQueue;

void TxQueue_Init(TxQueue *queue);
size_t TxQueue_Free(const TxQueue *queue);
/* Appends all len bytes, or nothing (returns false) when they do not fit. */
bool TxQueue_Push(TxQueue *queue, const uint8_t *data, size_t len);
bool TxQueue_Pop(TxQueue *queue, uint8_t *byte);

#endif
