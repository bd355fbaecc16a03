// The strain-gauge chain at 20 kHz: the card's y = 255/256 y + x/256 in Q16, then calibration and tare.
#pragma once

#include <stdint.h>

#include "fixed.h"

namespace tc {

inline int32_t clamp_raw(uint16_t raw) { return raw > kAdcMax ? kAdcMax : int32_t(raw); }

// One low-pass per cable; the state keeps 16 fractional bits, so the 1/256 step rounds instead of truncating.
class TensionFilter {
public:
    void prime(const uint16_t raw[kInputs]) {
        for (int ch = 0; ch < kInputs; ++ch) y_[ch] = clamp_raw(raw[ch]) << kFilterFrac;
    }
    void sample(const uint16_t raw[kInputs]) {
        for (int ch = 0; ch < kInputs; ++ch) {
            const int32_t x = clamp_raw(raw[ch]) << kFilterFrac;
            y_[ch] += (x - y_[ch] + (1 << (kFilterShift - 1))) >> kFilterShift;
        }
    }
    int32_t state(int ch) const { return y_[ch]; }  // ADC counts, Q16

private:
    int32_t y_[kInputs] = {};
};

// ADC counts to millinewtons per cable: gain (mN per count, Q16) times (filtered - zero offset).
struct Calibration {
    int32_t gain_q16[kInputs];
    int32_t offset_q16[kInputs];

    int32_t tension_mN(int ch, int32_t filtered_q16) const {
        return sat32(round_shift((int64_t(filtered_q16) - offset_q16[ch]) * gain_q16[ch], kFilterFrac + kGainFrac));
    }
};

// Zero-load offsets from the mean of 2^log2_count raw samples (cables slack at start-up).
class Tare {
public:
    void begin(int log2_count) {
        log2_ = log2_count;
        count_ = 0;
        for (int ch = 0; ch < kInputs; ++ch) sum_[ch] = 0;
    }
    // returns true once enough samples are in; then offset_q16() is valid
    bool add(const uint16_t raw[kInputs]) {
        if (done()) return true;
        for (int ch = 0; ch < kInputs; ++ch) sum_[ch] += clamp_raw(raw[ch]);
        ++count_;
        return done();
    }
    bool done() const { return count_ >= (uint32_t(1) << log2_); }
    int32_t offset_q16(int ch) const {
        const int64_t v = scale_up(sum_[ch], kFilterFrac);
        return int32_t(log2_ == 0 ? v : round_shift(v, log2_));
    }

private:
    int64_t sum_[kInputs] = {};
    uint32_t count_ = 0;
    int log2_ = 0;
};

}  // namespace tc
