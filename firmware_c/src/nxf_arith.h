/* Defined integer helpers for the firmware: C's own >> of a negative number is implementation-defined and its signed
 * overflow undefined, so every shift of a value that can be negative and every add that could leave int64 goes through
 * these. Python's >> is floor division by 2^s, which is what nxf_asr gives, on every compiler. */
#ifndef NXF_ARITH_H
#define NXF_ARITH_H

#include <stdint.h>

/* floor(x / 2^s), 0 < s < 63: Python's x >> s */
static inline int64_t nxf_asr(int64_t x, int32_t s)
{
    return x >= 0 ? x >> s : -1 - ((-1 - x) >> s);
}

/* floor((x + 2^(s-1)) / 2^s): round half up, firmware_py's (x + (1 << (s - 1))) >> s, without the add overflowing */
static inline int64_t nxf_rshr(int64_t x, int32_t s)
{
    return nxf_asr(x, s) + (int64_t)(((uint64_t)x >> (s - 1)) & 1u);
}

/* x * 2^s for |x| * 2^s within int64 (the caller's bound): firmware_py's x << s, also for negative x */
static inline int64_t nxf_shl(int64_t x, int32_t s)
{
    return x * ((int64_t)1 << s);
}

/* a + b; *over = 0, or +1 / -1 when the exact sum lies above INT64_MAX / below INT64_MIN (the result is then clamped) */
static inline int64_t nxf_add_checked(int64_t a, int64_t b, int32_t *over)
{
    if (b > 0 && a > INT64_MAX - b) {
        *over = 1;
        return INT64_MAX;
    }
    if (b < 0 && a < INT64_MIN - b) {
        *over = -1;
        return INT64_MIN;
    }
    *over = 0;
    return a + b;
}

/* floor(a / b) for b > 0: Python's a // b */
static inline int64_t nxf_floordiv(int64_t a, int64_t b)
{
    int64_t q = a / b;
    return (a % b != 0 && a < 0) ? q - 1 : q;
}

#endif
