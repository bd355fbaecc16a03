// Integer primitives of the fixed-point spec (host/fixedpoint.py): rounding shifts, saturation, tables.
#pragma once

#include <stdint.h>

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
inline int64_t clamp64(int64_t v, int64_t lo, int64_t hi) { return v < lo ? lo : v > hi ? hi : v; }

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

// sum of a[k] * b[k] over n int16 pairs, into 64 bits
inline int64_t dot16(const int16_t* a, const int16_t* b, int n) {
    int64_t acc = 0;
    for (int k = 0; k < n; ++k) acc += int32_t(a[k]) * int32_t(b[k]);
    return acc;
}

}  // namespace tc
