/* See numparse.h. */
#include "numparse.h"

#include <errno.h>
#include <stdlib.h>

int parse_uint_prefix(const char *s, uint64_t lo, uint64_t hi, uint64_t *out, const char **end) {
    if (*s < '0' || *s > '9') {
        return -1;
    }
    errno = 0;
    char *e;
    unsigned long long v = strtoull(s, &e, 10);
    if (errno != 0 || v < lo || v > hi) {
        return -1;
    }
    *out = (uint64_t)v;
    *end = e;
    return 0;
}

int parse_uint(const char *s, uint64_t lo, uint64_t hi, uint64_t *out) {
    const char *end;
    uint64_t v;
    if (parse_uint_prefix(s, lo, hi, &v, &end) != 0 || *end != '\0') {
        return -1;
    }
    *out = v;
    return 0;
}
