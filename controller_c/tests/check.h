/* Minimal test macros: count failures, report them, exit 1 if any. */
#ifndef CHECK_H
#define CHECK_H

#include <math.h>
#include <stdio.h>

static int g_failures;

#define CHECK(cond)                                                                                \
    do {                                                                                           \
        if (!(cond)) {                                                                             \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond);               \
            g_failures++;                                                                          \
        }                                                                                          \
    } while (0)

#define CHECK_NEAR(a, b, tol)                                                                      \
    do {                                                                                           \
        double a_ = (a), b_ = (b);                                                                 \
        if (!(fabs(a_ - b_) <= (tol))) {                                                           \
            fprintf(stderr, "%s:%d: CHECK_NEAR failed: %s = %.12g, expected %.12g\n", __FILE__,    \
                    __LINE__, #a, a_, b_);                                                         \
            g_failures++;                                                                          \
        }                                                                                          \
    } while (0)

static int check_report(const char *name) {
    if (g_failures) {
        fprintf(stderr, "%s: %d failure(s)\n", name, g_failures);
        return 1;
    }
    printf("%s: ok\n", name);
    return 0;
}

#endif
