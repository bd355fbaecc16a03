// Integer primitives of the fixed-point spec (host/fixedpoint.py): rounding shifts, saturation, tables.
#pragma once

#include <stdint.h>

#if defined(__ARM_FEATURE_DSP) && !defined(TC_PORTABLE_ONLY)
#include <arm_acle.h>
#define TC_DSP 1
#endif

#include "generated/formats.h"

namespace tc {

static_assert((-5 >> 1) == -3, "the arithmetic relies on arithmetic right shifts of negative numbers");
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "weight blobs are little-endian and read in place");

// (v + 2^(s-1)) >> s, s >= 1: round half up
inline int64_t round_shift(int64_t v, int s) { return (v + (int64_t(1) << (s - 1))) >> s; }

// v * 2^s; a left shift of a negative number is undefined in C++17, a multiplication is not
inline int64_t scale_up(int64_t v, int s) { return v * (int64_t(1) << s); }

inline int16_t sat16(int64_t v) { return v < INT16_MIN ? INT16_MIN : v > INT16_MAX ? INT16_MAX : int16_t(v); }
inline int32_t sat32(int64_t v) { return v < INT32_MIN ? INT32_MIN : v > INT32_MAX ? INT32_MAX : int32_t(v); }
// a * b as a 64-bit product: one SMULL (GCC emits a full 64 x 64 multiply when a is a sign-extended int16)
inline int64_t mul32x32(int32_t a, int32_t b) {
#ifdef TC_DSP
    int32_t lo, hi;
    asm("smull %0, %1, %2, %3" : "=r"(lo), "=r"(hi) : "r"(a), "r"(b));
    return int64_t((uint64_t(uint32_t(hi)) << 32) | uint32_t(lo));
#else
    return int64_t(a) * b;
#endif
}

// round_shift(v, s) known to fit 32 bits, 1 <= s <= 31 (the caller has bounded v): the 32-bit halves only
inline int32_t round_shift_to32(int64_t v, int s) {
    const uint64_t t = uint64_t(v) + (uint32_t(1) << (s - 1));
    return int32_t((uint32_t(t) >> s) | (uint32_t(t >> 32) << (32 - s)));
}

// an int32 saturated to int16 (one SSAT on the Cortex-M4)
inline int16_t sat16_32(int32_t v) {
#ifdef TC_DSP
    return int16_t(__ssat(v, 16));
#else
    return int16_t(v < INT16_MIN ? INT16_MIN : v > INT16_MAX ? INT16_MAX : v);
#endif
}
inline int64_t clamp64(int64_t v, int64_t lo, int64_t hi) { return v < lo ? lo : v > hi ? hi : v; }

// sat16(round_shift(v, s)), s >= 1. When the shifted value fits in 32 bits (always, for the LSTM's sums)
// it is formed from the two halves with 32-bit shifts and saturated in 32 bits: the same result, a third of the
// instructions of the 64-bit path on a 32-bit core.
inline int16_t round_shift_sat16(int64_t v, int s) {
    if (s < 1 || s > 31) return sat16(round_shift(v, s));
    const int64_t t = int64_t(uint64_t(v) + (uint32_t(1) << (s - 1)));  // a 32-bit constant: ADDS + ADC
    const uint32_t lo = uint32_t(t);
    const int32_t hi = int32_t(t >> 32);
    const int32_t r = int32_t((lo >> s) | (uint32_t(hi) << (32 - s)));
    if ((hi >> s) != (r >> 31)) return sat16(t >> s);  // does not fit in 32 bits
    return sat16_32(r);
}

// sat32(round_shift(v, s)), 1 <= s <= 31, by the same 32-bit halves as round_shift_sat16
inline int32_t round_shift_sat32(int64_t v, int s) {
    const int64_t t = int64_t(uint64_t(v) + (uint32_t(1) << (s - 1)));  // a 32-bit constant: ADDS + ADC
    const uint32_t lo = uint32_t(t);
    const int32_t hi = int32_t(t >> 32);
    const int32_t r = int32_t((lo >> s) | (uint32_t(hi) << (32 - s)));
    if ((hi >> s) != (r >> 31)) return hi < 0 ? INT32_MIN : INT32_MAX;  // beyond 32 bits: saturate by sign
    return r;
}

// v * mult / 2^shift, rounded and saturated (mult / 2^shift is a real scale factor)
inline int32_t requantize(int64_t v, int32_t mult, int shift) { return sat32(round_shift(v * mult, shift)); }

// f(x) for x with `frac` fractional bits from a table of f over [0, 2^range_log2], Q0.15 out; negative inputs by
// symmetry: odd f(-x) = -f(x) (tanh), else f(-x) = 1 - f(x) (sigmoid)
inline int16_t lut(const int16_t* table, int range_log2, int64_t x, int frac, bool odd) {
    const int seg = frac + range_log2 - kLutBits;
    const int64_t a = x < 0 ? -x : x;
    const int64_t end = int64_t(1) << (frac + range_log2);
    int64_t y;
    if (a >= end) {
        y = table[1 << kLutBits];
    } else {
        const int64_t i = a >> seg;
        const int64_t r = a & ((int64_t(1) << seg) - 1);
        y = table[i] + round_shift((table[i + 1] - table[i]) * r, seg);
    }
    if (x >= 0) return int16_t(y);
    return int16_t(odd ? -y : 32768 - y);
}

inline int16_t sigmoid_q15(int64_t z, int frac = kZFrac) { return lut(kSigmoidTable, kSigmoidRangeLog2, z, frac, false); }
inline int16_t tanh_q15(int64_t x, int frac = kZFrac) { return lut(kTanhTable, kTanhRangeLog2, x, frac, true); }

// lut() for a 32-bit input whose table steps (|t[i+1] - t[i]| < 2^13, checked below for the generated tables)
// keep the interpolation product in 32 bits: identical results in 32-bit arithmetic.
constexpr int max_step(const int16_t* t) {
    int m = 0;
    for (int i = 0; i < (1 << kLutBits); ++i) m = t[i + 1] - t[i] > m ? t[i + 1] - t[i] : t[i] - t[i + 1] > m ? t[i] - t[i + 1] : m;
    return m;
}
inline int16_t lut32(const int16_t* table, int range_log2, int32_t x, int frac, bool odd) {
    const int seg = frac + range_log2 - kLutBits;  // 1 ..  frac + range_log2 - 10 <= 18
    const uint32_t a = x < 0 ? 0u - uint32_t(x) : uint32_t(x);
    int32_t y;
    if (a >= (uint32_t(1) << (frac + range_log2))) {
        y = table[1 << kLutBits];
    } else {
        const uint32_t i = a >> seg;
        const int32_t r = int32_t(a & ((uint32_t(1) << seg) - 1));
        y = table[i] + (((table[i + 1] - table[i]) * r + (1 << (seg - 1))) >> seg);
    }
    if (x >= 0) return int16_t(y);
    return int16_t(odd ? -y : 32768 - y);
}

// sum of a[k] * b[k] over n int16 pairs, into 64 bits
inline int64_t dot16(const int16_t* a, const int16_t* b, int n) {
    int64_t acc = 0;
    for (int k = 0; k < n; ++k) acc += int32_t(a[k]) * int32_t(b[k]);
    return acc;
}

// Two rows of a matrix against one vector: *a0 += w0 . x, *a1 += w1 . x over N int16. The DSP path (Cortex-M4
// SMLALD: two 16 x 16 products into a 64-bit sum per instruction, the vector loaded once for both rows) gives
// the same integers as the portable one; it needs N % 4 == 0 and 4-byte aligned rows and vector, which the blob
// layout (8-byte aligned sections, rows of 32 or 64) and the callers' alignas provide.
template <int N>
inline void dot16_rows2(const int16_t* w0, const int16_t* w1, const int16_t* x, int64_t* a0, int64_t* a1) {
    // callers pass consecutive rows: w1 == w0 + N
#ifdef TC_DSP
    static_assert(N % 4 == 0 && 2 * N <= 1020, "the DSP path takes rows in steps of 4, the next row within reach");
    // Written in assembly because GCC spills the four 64-bit sums: per 4 elements one LDRD of x, one LDRD of each
    // row (the second row is the next one in memory, at +2N bytes) and four SMLALD, fully unrolled.
    uint32_t a0l = uint32_t(*a0), a0h = uint32_t(uint64_t(*a0) >> 32);
    uint32_t a1l = uint32_t(*a1), a1h = uint32_t(uint64_t(*a1) >> 32);
    const int16_t* pw = w0;
    const int16_t* px = x;
    uint32_t x0, x1, v0, v1;
    (void)w1;  // == w0 + N, reached through the immediate offset
    asm volatile(
        ".rept %c[blocks]\n"
        "ldrd %[x0], %[x1], [%[px]], #8\n"
        "ldrd %[v0], %[v1], [%[pw], %[next]]\n"
        "smlald %[a1l], %[a1h], %[v0], %[x0]\n"
        "smlald %[a1l], %[a1h], %[v1], %[x1]\n"
        "ldrd %[v0], %[v1], [%[pw]], #8\n"
        "smlald %[a0l], %[a0h], %[v0], %[x0]\n"
        "smlald %[a0l], %[a0h], %[v1], %[x1]\n"
        ".endr\n"
        : [a0l] "+r"(a0l), [a0h] "+r"(a0h), [a1l] "+r"(a1l), [a1h] "+r"(a1h), [pw] "+r"(pw), [px] "+r"(px),
          [x0] "=&r"(x0), [x1] "=&r"(x1), [v0] "=&r"(v0), [v1] "=&r"(v1)
        : [blocks] "i"(N / 4), [next] "I"(2 * N)
        : "memory");
    *a0 = int64_t((uint64_t(a0h) << 32) | a0l);
    *a1 = int64_t((uint64_t(a1h) << 32) | a1l);
#else
    *a0 += dot16(w0, x, N);
    *a1 += dot16(w1, x, N);
#endif
}

}  // namespace tc
