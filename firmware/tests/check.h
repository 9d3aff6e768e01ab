/* Minimal unit-test macros: a failed check prints where and why, and the test exits non-zero. */
#ifndef CHECK_H
#define CHECK_H

#include <inttypes.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

static int check_failures;
static int check_count;

#define CHECK(cond)                                                                  \
    do {                                                                             \
        check_count++;                                                               \
        if (!(cond)) {                                                               \
            check_failures++;                                                        \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                            \
    } while (0)

#define CHECK_EQ_INT(actual, expected)                                                                  \
    do {                                                                                                \
        const long long check_a = (long long)(actual);                                                  \
        const long long check_e = (long long)(expected);                                                \
        check_count++;                                                                                  \
        if (check_a != check_e) {                                                                       \
            check_failures++;                                                                           \
            fprintf(stderr, "%s:%d: %s is %lld, expected %lld\n", __FILE__, __LINE__, #actual, check_a, \
                    check_e);                                                                           \
        }                                                                                               \
    } while (0)

#define CHECK_EQ_STR(actual, expected)                                                                        \
    do {                                                                                                      \
        check_count++;                                                                                        \
        if (strcmp((actual), (expected)) != 0) {                                                              \
            check_failures++;                                                                                 \
            fprintf(stderr, "%s:%d: %s is \"%s\", expected \"%s\"\n", __FILE__, __LINE__, #actual, (actual), \
                    (expected));                                                                              \
        }                                                                                                     \
    } while (0)

static int check_report(const char *name)
{
    printf("%s: %d checks, %d failed\n", name, check_count, check_failures);
    return (check_failures == 0 && check_count > 0) ? 0 : 1;
}

#endif
