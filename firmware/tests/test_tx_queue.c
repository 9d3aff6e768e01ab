#include "check.h"
#include "tx_queue.h"

int main(void)
{
    TxQueue q;
    uint8_t byte = 0;
    uint8_t block[100];
    for (size_t i = 0; i < sizeof block; i++) {
        block[i] = (uint8_t)i;
    }
    TxQueue_Init(&q);
    CHECK(!TxQueue_Pop(&q, &byte));
    CHECK_EQ_INT(TxQueue_Free(&q), TX_QUEUE_SIZE);
    /* Fill to 500 bytes: a 100-byte line no longer fits and is refused whole. */
    for (int i = 0; i < 5; i++) {
        CHECK(TxQueue_Push(&q, block, sizeof block));
    }
    CHECK(!TxQueue_Push(&q, block, sizeof block));
    CHECK_EQ_INT(TxQueue_Free(&q), TX_QUEUE_SIZE - 500u);
    /* Drain, wrapping the indices many times; order and content are kept. */
    int ok = 1;
    for (int round = 0; round < 1000; round++) {
        for (size_t i = 0; i < sizeof block; i++) {
            ok = ok && TxQueue_Pop(&q, &byte) && byte == block[i];
        }
        ok = ok && TxQueue_Push(&q, block, sizeof block);
    }
    CHECK(ok);
    CHECK_EQ_INT(TxQueue_Free(&q), TX_QUEUE_SIZE - 500u);
    return check_report("tx_queue");
}
