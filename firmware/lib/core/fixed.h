// Integer primitives of the fixed-point spec (host/fixedpoint.py): rounding shifts, saturation, tables.
#pragma once

#include <stdint.h>

// The Cortex-M4 paths use inline assembly, never <arm_acle.h>: its saturation intrinsics (__ssat) are missing
// from older GCC releases' header, whose C++ side is broken besides (GCC PR 81497), so the code compiles the
// same with any arm-none-eabi-gcc that knows the instructions.
#if defined(__ARM_FEATURE_DSP) && !defined(TC_PORTABLE_ONLY)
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

// an int32 saturated to int16 (one SSAT on the Cortex-M4); a value known at compile time takes the portable
// expression, which the compiler folds, where the assembly would hide the constant from it
inline int16_t sat16_32(int32_t v) {
#ifdef TC_DSP
    if (!__builtin_constant_p(v)) {
        int32_t r;
        asm("ssat %0, #16, %1" : "=r"(r) : "r"(v));  // not volatile: no side effect but the Q flag, never read
        return int16_t(r);
    }
#endif
    return int16_t(v < INT16_MIN ? INT16_MIN : v > INT16_MAX ? INT16_MAX : v);
}
inline int64_t clamp64(int64_t v, int64_t lo, int64_t hi) { return v < lo ? lo : v > hi ? hi : v; }

// sat32(v >> s), 1 <= s <= 31, from the two 32-bit halves with 32-bit shifts: the same result as the 64-bit
// shift, a third of its instructions on a 32-bit core
inline int32_t shift_sat32(int64_t v, int s) {
    const uint32_t lo = uint32_t(v);
    const int32_t hi = int32_t(v >> 32);
    const int32_t r = int32_t((lo >> s) | (uint32_t(hi) << (32 - s)));
    if ((hi >> s) != (r >> 31)) return hi < 0 ? INT32_MIN : INT32_MAX;  // beyond 32 bits: saturate by sign
    return r;
}

// sat32(round_shift(v, s)), 1 <= s <= 31
inline int32_t round_shift_sat32(int64_t v, int s) {
    return shift_sat32(int64_t(uint64_t(v) + (uint32_t(1) << (s - 1))), s);  // a 32-bit constant: ADDS + ADC
}

// sat16(round_shift(v, s)), s >= 1: beyond int32 is beyond int16 with the same sign, so saturating twice is exact
inline int16_t round_shift_sat16(int64_t v, int s) {
    if (s < 1 || s > 31) return sat16(round_shift(v, s));
    return sat16_32(round_shift_sat32(v, s));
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

// the largest step between neighbouring table entries
constexpr int max_step(const int16_t* t) {
    int m = 0;
    for (int i = 0; i < (1 << kLutBits); ++i) m = t[i + 1] - t[i] > m ? t[i + 1] - t[i] : t[i] - t[i + 1] > m ? t[i] - t[i + 1] : m;
    return m;
}

// The table lookups without the branches of the symmetry: one word per segment over negative and positive inputs,
// the segment's left-end value in the low half and its slope in the high half. A mirrored segment interpolates
// from its other end, so rounding half up there becomes rounding half down: floor((d r + 2^(s-1) - 1) / 2^s)
// (-floor(u) == floor(1 - u - 2^-s) for u in units of 2^-s). Segments beyond the table hold the end value with
// slope 0. Exactly host/fixedpoint.py's lut() for every input (tests/test_fixedpoint.py checks this through the
// native build: every int16 gate input, and cell inputs at every cell_frac).
template <int Half>
struct SegmentTable {
    uint32_t word[2 * Half];
    const uint32_t* middle() const { return word + Half; }
};

constexpr uint32_t segment_word(int left, int slope) {
    return uint32_t(uint16_t(int16_t(left))) | (uint32_t(uint16_t(int16_t(slope))) << 16);
}

template <int Half>
constexpr SegmentTable<Half> make_segment_table(const int16_t* t, bool odd) {
    constexpr int n = 1 << kLutBits;
    static_assert(Half >= n, "the table covers at least [-2^range, 2^range)");
    SegmentTable<Half> s{};
    for (int j = -Half; j < Half; ++j) {
        int left = 0, slope = 0;
        if (j >= n) {
            left = t[n];
        } else if (j >= 0) {
            left = t[j], slope = t[j + 1] - t[j];
        } else if (j < -n) {
            left = odd ? -t[n] : 32768 - t[n];
        } else {  // the segment [j, j + 1) mirrors [-j - 1, -j]
            left = odd ? -t[-j] : 32768 - t[-j], slope = t[-j] - t[-j - 1];
        }
        s.word[j + Half] = segment_word(left, slope);
    }
    return s;
}

// sigmoid of any int16 pre-activation (Q4.11) needs segments [-1024, 1024), tanh [-2048, 2048); the cell's tanh
// clamps its segment index into the latter
inline constexpr int kSigmoidHalf = 1 << (15 - (kZFrac + kSigmoidRangeLog2 - kLutBits));
inline constexpr int kTanhHalf = 1 << (15 - (kZFrac + kTanhRangeLog2 - kLutBits));
static_assert(kSigmoidHalf >= (1 << kLutBits) && kTanhHalf == 2 * (1 << kLutBits),
              "segment tables sized for int16 gates");
inline constexpr SegmentTable<kSigmoidHalf> kSigmoidSegments = make_segment_table<kSigmoidHalf>(kSigmoidTable, false);
inline constexpr SegmentTable<kTanhHalf> kTanhSegments = make_segment_table<kTanhHalf>(kTanhTable, true);

// one segment word interpolated at r (0 <= r < 2^seg); x_sign = x >> 31 selects the rounding of mirrored segments
inline int32_t segment_value(uint32_t w, int32_t r, int32_t x_sign, int seg) {
    const int32_t t = int32_t(int16_t(w >> 16)) * r + ((1 << (seg - 1)) + x_sign);
    return int32_t(int16_t(w)) + (t >> seg);
}

// lut(SIGMOID_TABLE / TANH_TABLE, ...) of an int16 gate pre-activation with kZFrac fractional bits
inline int32_t sigmoid_gate(int32_t z) {
    constexpr int seg = kZFrac + kSigmoidRangeLog2 - kLutBits;
    return segment_value(kSigmoidSegments.middle()[z >> seg], z & ((1 << seg) - 1), z >> 31, seg);
}
inline int32_t tanh_gate(int32_t z) {
    constexpr int seg = kZFrac + kTanhRangeLog2 - kLutBits;
    return segment_value(kTanhSegments.middle()[z >> seg], z & ((1 << seg) - 1), z >> 31, seg);
}
// lut(TANH_TABLE, TANH_RANGE_LOG2, c, frac, odd) of any int32 c
constexpr int tanh_cell_segment(int frac) { return frac + kTanhRangeLog2 - kLutBits; }  // log2 of its width
inline int32_t tanh_cell(int32_t c, int frac) {
    const int seg = tanh_cell_segment(frac);
    int32_t j = c >> seg;
    j = j < -kTanhHalf ? -kTanhHalf : j > kTanhHalf - 1 ? kTanhHalf - 1 : j;  // beyond the table: slope 0, any r
    return segment_value(kTanhSegments.middle()[j], c & ((1 << seg) - 1), c >> 31, seg);
}

// sum of a[k] * b[k] over n int16 pairs, into 64 bits
inline int64_t dot16(const int16_t* a, const int16_t* b, int n) {
    int64_t acc = 0;
    for (int k = 0; k < n; ++k) acc += int32_t(a[k]) * int32_t(b[k]);
    return acc;
}

// w . x over N int16 into 64 bits; on the Cortex-M4 per 4 elements two LDRD and two SMLALD (the same integers)
template <int N>
inline int64_t dot16_row(const int16_t* w, const int16_t* x) {
#ifdef TC_DSP
    static_assert(N % 4 == 0, "the DSP path takes the row in steps of 4");
    uint32_t lo = 0, hi = 0, x0, x1, v0, v1;
    const int16_t* pw = w;
    const int16_t* px = x;
    asm volatile(
        ".rept %c[blocks]\n"
        "ldrd %[x0], %[x1], [%[px]], #8\n"
        "ldrd %[v0], %[v1], [%[pw]], #8\n"
        "smlald %[lo], %[hi], %[v0], %[x0]\n"
        "smlald %[lo], %[hi], %[v1], %[x1]\n"
        ".endr\n"
        : [lo] "+r"(lo), [hi] "+r"(hi), [pw] "+r"(pw), [px] "+r"(px), [x0] "=&r"(x0), [x1] "=&r"(x1),
          [v0] "=&r"(v0), [v1] "=&r"(v1)
        : [blocks] "i"(N / 4)
        : "memory");
    return int64_t((uint64_t(hi) << 32) | lo);
#else
    return dot16(w, x, N);
#endif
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
