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
        for (int r = 0; r < 4 * H; ++r) {
            const int64_t from_x = dot16(w_ih + kInputs * r, x, kInputs);
            const int64_t acc = bias[r] + scale_up(from_x, kQ15 - kXFrac) + dot16(w_hh + H * r, h_, H);
            z_[r] = sat16(round_shift(acc, frac[r] + kQ15 - kZFrac));
        }
        // PyTorch's gate order: input, forget, cell candidate, output
        for (int j = 0; j < H; ++j) {
            const int64_t i = sigmoid_q15(z_[j]);
            const int64_t f = sigmoid_q15(z_[H + j]);
            const int64_t g = tanh_q15(z_[2 * H + j]);
            const int64_t o = sigmoid_q15(z_[3 * H + j]);
            c_[j] = sat32(round_shift(f * c_[j] + scale_up(i * g, cell_frac_ - kQ15), kQ15));
            h_[j] = sat16(round_shift(o * tanh_q15(c_[j], cell_frac_), kQ15));
        }

        const int16_t* w1 = at<int16_t>(Layout::fc1_w);
        const uint8_t* frac1 = at<uint8_t>(Layout::fc1_frac);
        const int64_t* b1 = at<int64_t>(Layout::fc1_bias);
        for (int r = 0; r < kHead; ++r) {
            const int16_t v = sat16(round_shift(b1[r] + dot16(w1 + H * r, h_, H), frac1[r] + kQ15 - head_frac_));
            a_[r] = v < 0 ? 0 : v;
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

    const uint8_t* blob_ = nullptr;
    int cell_frac_ = kCellFracMin;
    int head_frac_ = 0;
    int16_t h_[H] = {};
    int32_t c_[H] = {};
    int16_t z_[4 * H] = {};
    int16_t a_[kHead] = {};
};

}  // namespace tc
