#include "tx_queue.h"

void TxQueue_Init(TxQueue *queue)
{
    queue->head = 0;
    queue->tail = 0;
}

size_t TxQueue_Free(const TxQueue *queue)
{
    return TX_QUEUE_SIZE - (size_t)(queue->head - queue->tail);
}

bool TxQueue_Push(TxQueue *queue, const uint8_t *data, size_t len)
{
    if (len > TxQueue_Free(queue)) {
        return false;
    }
    for (size_t i = 0; i < len; i++) {
        queue->data[queue->head % TX_QUEUE_SIZE] = data[i];
        queue->head++;
    }
    return true;
}

bool TxQueue_Pop(TxQueue *queue, uint8_t *byte)
{
    if (queue->head == queue->tail) {
        return false;
    }
    *byte = queue->data[queue->tail % TX_QUEUE_SIZE];
    queue->tail++;
    return true;
}
