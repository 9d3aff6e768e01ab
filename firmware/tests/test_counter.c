#include "check.h"
#include "counter.h"

static void test_forward_and_backward(void)
{
    Counter c;
    Counter_Init(&c, 1000u);
    CHECK_EQ_INT(Counter_Value(&c), 0);
    CHECK_EQ_INT(Counter_Update(&c, 1500u), 500);
    CHECK_EQ_INT(Counter_Update(&c, 200u), -800);
}

static void test_wraps_past_32_bits_both_ways(void)
{
    Counter c;
    Counter_Init(&c, 0xFFFFFF00u);
    CHECK_EQ_INT(Counter_Update(&c, 0x00000100u), 0x200);
    /* Many forward wraps in steps below 2^31: the 64-bit count keeps going. */
    int64_t expected = 0x200;
    uint32_t raw = 0x00000100u;
    for (int i = 0; i < 10; i++) {
        raw += 0x70000000u;
        expected += 0x70000000;
        CHECK_EQ_INT(Counter_Update(&c, raw), expected);
    }
    CHECK(Counter_Value(&c) > (int64_t)0x100000000 * 3);
    for (int i = 0; i < 20; i++) {
        raw -= 0x70000000u;
        expected -= 0x70000000;
        CHECK_EQ_INT(Counter_Update(&c, raw), expected);
    }
    CHECK(Counter_Value(&c) < -(int64_t)0x100000000 * 3);
}

static void test_largest_steps(void)
{
    Counter c;
    Counter_Init(&c, 0u);
    CHECK_EQ_INT(Counter_Update(&c, 0x7FFFFFFFu), 0x7FFFFFFF);
    Counter_Init(&c, 0u);
    CHECK_EQ_INT(Counter_Update(&c, 0x80000000u), -(int64_t)0x80000000);
}

static void test_reset_and_wire(void)
{
    Counter c;
    Counter_Init(&c, 50u);
    (void)Counter_Update(&c, 80u);
    Counter_Reset(&c);
    CHECK_EQ_INT(Counter_Value(&c), 0);
    CHECK_EQ_INT(Counter_Update(&c, 75u), -5);
    CHECK_EQ_INT(Counter_Wire(-5), 0xFFFFFFFBu);
    CHECK_EQ_INT(Counter_Wire((int64_t)0x100000005), 5u);
}

int main(void)
{
    test_forward_and_backward();
    test_wraps_past_32_bits_both_ways();
    test_largest_steps();
    test_reset_and_wire();
    return check_report("counter");
}
