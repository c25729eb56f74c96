/* Checked parsing of command-line numbers, shared by actuator_controller and tools/rig_host. */
#ifndef NUMPARSE_H
#define NUMPARSE_H

#include <stdint.h>

/* A decimal integer in [lo, hi] at the start of s: digits only (no sign, no blanks, which strtoull
 * would accept), no overflow. Returns 0 and sets *out and *end (the first character after the
 * digits), or -1. */
int parse_uint_prefix(const char *s, uint64_t lo, uint64_t hi, uint64_t *out, const char **end);
/* The same for the whole of s: nothing may follow the digits. */
int parse_uint(const char *s, uint64_t lo, uint64_t hi, uint64_t *out);

#endif
