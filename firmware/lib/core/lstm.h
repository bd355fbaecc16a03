// The streaming integer LSTM-H -> FC-32 -> ReLU -> FC-3 tension model, read in place from a checked weight blob.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "fixed.h"
#include "generated/blob_layout.h"
#include "weights.h"

namespace tc {

// One step per control tick: cable commands (nm) in, predicted unloaded tensions F_int (mN) out.
// State is h (int16, Q0.15) and c (int32, cell_frac bits); weights stay in the blob (flash), nothing is copied.
static_assert(max_step(kSigmoidTable) < (1 << 13) && max_step(kTanhTable) < (1 << 13),
              "lut32 needs table steps below 2^13");
static_assert(kCellFracMax + kTanhRangeLog2 < 31, "lut32 needs the cell's table range inside 31 bits");

template <int H>
class TensionModel {
public:
    static constexpr int kHidden = H;
    using Layout = BlobLayout<H>;

    // blob must have passed check_blob with info.hidden == H, and must outlive the model
    void bind(const uint8_t* blob, const BlobInfo& info) {
        blob_ = blob;
        cell_frac_ = info.cell_frac;
        head_frac_ = info.head_frac;
        bounded_gates_ = gates_fit_32_bits();
        reset();
    }
    bool bound() const { return blob_ != nullptr; }

    void reset() {
        for (int j = 0; j < H; ++j) {
            h_[j] = 0;
            c_[j] = 0;
        }
    }

    void step(const int32_t q_nm[kInputs], int32_t f_int_mN[kOutputs]) {
        const int32_t* in_offset = at<int32_t>(Layout::in_offset_nm);
        const int32_t* in_mult = at<int32_t>(Layout::in_mult);
        const uint8_t* in_shift = at<uint8_t>(Layout::in_shift);
        int16_t x[kInputs];
        for (int k = 0; k < kInputs; ++k)
            x[k] = sat16(round_shift((int64_t(q_nm[k]) - in_offset[k]) * in_mult[k], in_shift[k]));

        // gate pre-activations from the previous h, all rows before any state changes
        const int16_t* w_ih = at<int16_t>(Layout::w_ih);
        const int16_t* w_hh = at<int16_t>(Layout::w_hh);
        const uint8_t* frac = at<uint8_t>(Layout::lstm_frac);
        const int64_t* bias = at<int64_t>(Layout::lstm_bias);
        // the input part enters at Q15 scale: x * 2^(15 - 12) fits an int32, and w * (8 x) = 8 (w x) exactly,
        // so each term is one 32 x 32 -> 64 multiply-accumulate (SMLAL)
        int32_t x_q15[kInputs];
        for (int k = 0; k < kInputs; ++k) x_q15[k] = int32_t(x[k]) * (1 << (kQ15 - kXFrac));
        for (int r = 0; r < 4 * H; r += 2) {
            const int16_t* u = w_ih + kInputs * r;  // rows r and r + 1, 3 weights each
            int64_t a0 = bias[r] + int64_t(u[0]) * x_q15[0] + int64_t(u[1]) * x_q15[1] + int64_t(u[2]) * x_q15[2];
            int64_t a1 = bias[r + 1] + int64_t(u[3]) * x_q15[0] + int64_t(u[4]) * x_q15[1] + int64_t(u[5]) * x_q15[2];
            dot16_rows2<H>(w_hh + H * r, w_hh + H * (r + 1), h_, &a0, &a1);
            if (bounded_gates_) {
                z_[r] = sat16_32(round_shift_to32(a0, frac[r] + kQ15 - kZFrac));
                z_[r + 1] = sat16_32(round_shift_to32(a1, frac[r + 1] + kQ15 - kZFrac));
            } else {
                z_[r] = round_shift_sat16(a0, frac[r] + kQ15 - kZFrac);
                z_[r + 1] = round_shift_sat16(a1, frac[r + 1] + kQ15 - kZFrac);
            }
        }
        // PyTorch's gate order: input, forget, cell candidate, output
        for (int j = 0; j < H; ++j) {
            const int32_t i = lut32(kSigmoidTable, kSigmoidRangeLog2, z_[j], kZFrac, false);
            const int32_t f = lut32(kSigmoidTable, kSigmoidRangeLog2, z_[H + j], kZFrac, false);
            const int32_t g = lut32(kTanhTable, kTanhRangeLog2, z_[2 * H + j], kZFrac, true);
            const int32_t o = lut32(kSigmoidTable, kSigmoidRangeLog2, z_[3 * H + j], kZFrac, false);
            // i g < 2^30 and the scale 2^(cell_frac - 15) <= 2^9: both terms are 32 x 32 -> 64 products
            const int64_t cell = mul32x32(f, c_[j]) + mul32x32(i * g, int32_t(1) << (cell_frac_ - kQ15));
            c_[j] = round_shift_sat32(cell, kQ15);
            const int32_t hv = (o * lut32(kTanhTable, kTanhRangeLog2, c_[j], cell_frac_, true) + (1 << (kQ15 - 1))) >> kQ15;
            h_[j] = sat16_32(hv);
        }

        const int16_t* w1 = at<int16_t>(Layout::fc1_w);
        const uint8_t* frac1 = at<uint8_t>(Layout::fc1_frac);
        const int64_t* b1 = at<int64_t>(Layout::fc1_bias);
        for (int r = 0; r < kHead; r += 2) {
            int64_t acc[2] = {b1[r], b1[r + 1]};
            dot16_rows2<H>(w1 + H * r, w1 + H * (r + 1), h_, &acc[0], &acc[1]);
            for (int q = 0; q < 2; ++q) {
                const int16_t v = round_shift_sat16(acc[q], frac1[r + q] + kQ15 - head_frac_);
                a_[r + q] = v < 0 ? 0 : v;
            }
        }
        const int16_t* w2 = at<int16_t>(Layout::fc2_w);
        const uint8_t* frac2 = at<uint8_t>(Layout::fc2_frac);
        const int64_t* b2 = at<int64_t>(Layout::fc2_bias);
        const int32_t* out_offset = at<int32_t>(Layout::out_offset_mN);
        const int32_t* out_mult = at<int32_t>(Layout::out_mult);
        const uint8_t* out_shift = at<uint8_t>(Layout::out_shift);
        for (int r = 0; r < kOutputs; ++r) {
            const int32_t y = sat32(round_shift(b2[r] + dot16(w2 + kHead * r, a_, kHead), frac2[r] + head_frac_ - kYFrac));
            f_int_mN[r] = sat32(int64_t(out_offset[r]) + requantize(y, out_mult[r], out_shift[r]));
        }
    }

    const int16_t* hidden_state() const { return h_; }
    const int32_t* cell_state() const { return c_; }

private:
    template <typename T>
    const T* at(size_t offset) const { return reinterpret_cast<const T*>(blob_ + offset); }

    // Whether every gate sum, shifted, fits 32 bits, so step() may skip that check: |sum| <= |bias| +
    // 3 * 2^15 * 2^18 (input part) + H * 2^30 (recurrent part) < 2^37 once |bias| <= 2^35, and a shift of 6 or
    // more then leaves < 2^31. Checked once per blob.
    bool gates_fit_32_bits() const {
        const uint8_t* frac = at<uint8_t>(Layout::lstm_frac);
        const int64_t* bias = at<int64_t>(Layout::lstm_bias);
        static_assert(3 * (int64_t(1) << 33) + H * (int64_t(1) << 30) + (int64_t(1) << 35) < (int64_t(1) << 37),
                      "gate sums bounded by 2^37");
        for (int r = 0; r < 4 * H; ++r) {
            const int s = frac[r] + kQ15 - kZFrac;
            if (s < 6 || s > 31 || bias[r] > (int64_t(1) << 35) || bias[r] < -(int64_t(1) << 35)) return false;
        }
        return true;
    }

    const uint8_t* blob_ = nullptr;
    int cell_frac_ = kCellFracMin;
    int head_frac_ = 0;
    bool bounded_gates_ = false;
    alignas(8) int16_t h_[H] = {};  // aligned for the word loads of dot16_rows2
    int32_t c_[H] = {};
    int16_t z_[4 * H] = {};
    alignas(8) int16_t a_[kHead] = {};
};

}  // namespace tc
