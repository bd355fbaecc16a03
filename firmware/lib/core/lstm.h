// The streaming integer LSTM-H -> FC-32 -> ReLU -> FC-3 tension model and its deadband head, read in place from a
// checked weight blob.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "fixed.h"
#include "generated/blob_layout.h"
#include "weights.h"

namespace tc {

// One step per control tick: cable commands (nm) in, predicted unloaded tensions F_int (mN) out.
// State is h (int16, Q0.15) and c (int32, cell_frac bits); weights stay in the blob (flash). The Cortex-M4 loops
// keep per-row records (bias with rounding, shift, input weights) in a RAM workspace derived from the blob.
static_assert(max_step(kSigmoidTable) < (1 << 13) && max_step(kTanhTable) < (1 << 13),
              "the segment tables need slopes below 2^13: slope * r (r < 2^(frac + range - 10) <= 2^17) fits 31 bits");
static_assert(kCellFracMax + kTanhRangeLog2 < 31, "the cell's table range inside 31 bits");
static_assert(2 * kQ15 - 1 - kCellFracMax >= 0, "the cell's rounding divisible by its scale");

// The Cortex-M4 gate loop takes the commands three at a time: a group of three per pass, zero past the last cable
#define TC_INPUT_GROUPS ((TC_CABLES + 2) / 3)
inline constexpr int kInputGroups = TC_INPUT_GROUPS;
static_assert(kInputGroups >= 1 && kInputGroups <= 2, "the M4 gate loop takes one or two groups of three inputs");

#ifdef TC_DSP
// The records and argument blocks of the Cortex-M4 loops (lstm_m4.cpp), which read them at fixed offsets
struct RowPair {        // two consecutive rows of a matrix: 36 bytes, word aligned
    int16_t u[6];       // the rows' weights of the first three inputs (gates only): row 0's, then row 1's
    uint32_t bias[4];   // each row's bias + 2^(s-1) (its rounding), as low and high words
    uint8_t shift[4];   // s0, 32 - s0, s1, 32 - s1
    int16_t z[2];       // the rows' outputs
};
struct RowPass {
    int32_t x_q15[3];   // the first group of inputs
    RowPair* first;
    RowPair* end;
#if TC_INPUT_GROUPS > 1
    int32_t x_more_q15[3];   // the second group
    const int16_t* more_u;   // its weights: six per row pair (as RowPair::u), pair after pair
#endif
};
struct CellConstants {
    const uint32_t* sigmoid;  // the segment tables' middles
    const uint32_t* tanh;
    int32_t scale;            // 2^(cell_frac - 15)
    int32_t round;            // 2^(29 - cell_frac)
};
struct HiddenConstants {
    const uint32_t* sigmoid;
    const uint32_t* tanh;
    int32_t seg, mask, half;  // the cell's tanh segments: 2^seg wide
    int16_t* h_end;
};

// The M4 loops' records, derived from one blob: one workspace serves every model of the image, refilled when a
// model bound to another blob steps (the application and the bench bind one blob at a time)
struct ModelWorkspace {
    const uint8_t* blob;  // the records' blob
    RowPair pairs[2 * kSupportedHidden[1] + kHead / 2];
#if TC_INPUT_GROUPS > 1
    int16_t more_u[2 * kSupportedHidden[1] * 6];  // the gate pairs' weights of inputs 4 to 6 (RowPass::more_u)
#endif
};
ModelWorkspace& m4_workspace();

extern "C" {
void tc_m4_gates_32(const RowPass*, const int16_t* w_hh, const int16_t* h);
void tc_m4_gates_64(const RowPass*, const int16_t* w_hh, const int16_t* h);
void tc_m4_head_32(const RowPass*, const int16_t* w, const int16_t* h);
void tc_m4_head_64(const RowPass*, const int16_t* w, const int16_t* h);
void tc_m4_cells_32(const RowPair* gates, int32_t* c, const int32_t* c_end, const CellConstants*);
void tc_m4_cells_64(const RowPair* gates, int32_t* c, const int32_t* c_end, const CellConstants*);
void tc_m4_hidden_32(const RowPair* gates, const int32_t* c, int16_t* h, const HiddenConstants*);
void tc_m4_hidden_64(const RowPair* gates, const int32_t* c, int16_t* h, const HiddenConstants*);
}
template <int H>
struct M4Loops;
template <>
struct M4Loops<32> {
    static constexpr auto gates = tc_m4_gates_32, head = tc_m4_head_32;
    static constexpr auto cells = tc_m4_cells_32;
    static constexpr auto hidden = tc_m4_hidden_32;
};
template <>
struct M4Loops<64> {
    static constexpr auto gates = tc_m4_gates_64, head = tc_m4_head_64;
    static constexpr auto cells = tc_m4_cells_64;
    static constexpr auto hidden = tc_m4_hidden_64;
};
#endif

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
        bounded_gates_ = rows_fit_32_bits(Layout::lstm_frac, Layout::lstm_bias, 4 * H, kQ15 - kZFrac);
#ifdef TC_DSP
        m4_ = bounded_gates_ && rows_fit_32_bits(Layout::fc1_frac, Layout::fc1_bias, kHead, kQ15 - head_frac_);
        if (m4_) fill_workspace();
#endif
        reset();
    }
    bool bound() const { return blob_ != nullptr; }

    void reset() {
        for (int j = 0; j < H; ++j) {
            h_[j] = 0;
            c_[j] = 0;
        }
    }

    // lambda_mN (optional): the model's deadband per cable for this tick, its head clamped to [floor, ceiling]
    void step(const int32_t q_nm[kInputs], int32_t f_int_mN[kOutputs], int32_t* lambda_mN = nullptr) {
        const int32_t* in_offset = at<int32_t>(Layout::in_offset_nm);
        const int32_t* in_mult = at<int32_t>(Layout::in_mult);
        const uint8_t* in_shift = at<uint8_t>(Layout::in_shift);
        int16_t x[kInputs];
        for (int k = 0; k < kInputs; ++k)
            x[k] = sat16(round_shift((int64_t(q_nm[k]) - in_offset[k]) * in_mult[k], in_shift[k]));

        // the input part enters at Q15 scale: x * 2^(15 - 12) fits an int32, and w * (8 x) = 8 (w x) exactly,
        // so each term is one 32 x 32 -> 64 multiply-accumulate (SMLAL)
        int32_t x_q15[kInputs];
        for (int k = 0; k < kInputs; ++k) x_q15[k] = int32_t(x[k]) * (1 << (kQ15 - kXFrac));
#ifdef TC_DSP
        if (m4_) {
            step_m4(x_q15);
        } else {
            step_portable(x_q15);
        }
#else
        step_portable(x_q15);
#endif
        const int16_t* w2 = at<int16_t>(Layout::fc2_w);
        const uint8_t* frac2 = at<uint8_t>(Layout::fc2_frac);
        const int64_t* b2 = at<int64_t>(Layout::fc2_bias);
        const int32_t* out_offset = at<int32_t>(Layout::out_offset_mN);
        const int32_t* out_mult = at<int32_t>(Layout::out_mult);
        const uint8_t* out_shift = at<uint8_t>(Layout::out_shift);
        for (int r = 0; r < kOutputs; ++r) {
            const int64_t sum = b2[r] + dot16_row<kHead>(w2 + kHead * r, a_);
            const int32_t y = sat32(round_shift(sum, frac2[r] + head_frac_ - kYFrac));
            f_int_mN[r] = sat32(int64_t(out_offset[r]) + requantize(y, out_mult[r], out_shift[r]));
        }
        if (lambda_mN) deadband(lambda_mN);
    }

    // the deadband head on the same FC-32 activations: mN at the row's scale, one rounding, then the clamp
    void deadband(int32_t lambda_mN[kOutputs]) const {
        const int16_t* w = at<int16_t>(Layout::lam_w);
        const uint8_t* shift = at<uint8_t>(Layout::lam_shift);
        const int64_t* bias = at<int64_t>(Layout::lam_bias);
        const int32_t* floor = at<int32_t>(Layout::lam_floor_mN);
        const int32_t* ceil = at<int32_t>(Layout::lam_ceil_mN);
        for (int r = 0; r < kOutputs; ++r) {
            const int32_t raw = sat32(round_shift(bias[r] + dot16_row<kHead>(w + kHead * r, a_), shift[r]));
            lambda_mN[r] = raw < floor[r] ? floor[r] : raw > ceil[r] ? ceil[r] : raw;
        }
    }

    const int16_t* hidden_state() const { return h_; }
    const int32_t* cell_state() const { return c_; }

private:
    template <typename T>
    const T* at(size_t offset) const { return reinterpret_cast<const T*>(blob_ + offset); }

    // the i g term's scale 2^(cell_frac - 15) and the cell's rounding 2^14 divided by it (see step_portable)
    int32_t cell_scale() const { return int32_t(1) << (cell_frac_ - kQ15); }
    int32_t cell_round() const { return int32_t(1) << (2 * kQ15 - 1 - cell_frac_); }

    // gate pre-activations from the previous h, all rows before any state changes; then the units; then FC-32
    void step_portable(const int32_t x_q15[kInputs]) {
        int16_t z[4 * H];
        const int16_t* w_ih = at<int16_t>(Layout::w_ih);
        const int16_t* w_hh = at<int16_t>(Layout::w_hh);
        const uint8_t* frac = at<uint8_t>(Layout::lstm_frac);
        const int64_t* bias = at<int64_t>(Layout::lstm_bias);
        for (int r = 0; r < 4 * H; r += 2) {
            const int16_t* u = w_ih + kInputs * r;  // rows r and r + 1, kInputs weights each
            int64_t a0 = bias[r], a1 = bias[r + 1];
            for (int k = 0; k < kInputs; ++k) {
                a0 += int64_t(u[k]) * x_q15[k];
                a1 += int64_t(u[kInputs + k]) * x_q15[k];
            }
            dot16_rows2<H>(w_hh + H * r, w_hh + H * (r + 1), h_, &a0, &a1);
            if (bounded_gates_) {
                z[r] = sat16_32(round_shift_to32(a0, frac[r] + kQ15 - kZFrac));
                z[r + 1] = sat16_32(round_shift_to32(a1, frac[r + 1] + kQ15 - kZFrac));
            } else {
                z[r] = round_shift_sat16(a0, frac[r] + kQ15 - kZFrac);
                z[r + 1] = round_shift_sat16(a1, frac[r + 1] + kQ15 - kZFrac);
            }
        }
        // PyTorch's gate order: input, forget, cell candidate, output. The cell's rounding 2^14 enters the
        // i g term before its scale 2^(cell_frac - 15) <= 2^9, which divides it: (i g + 2^(29 - cell_frac)) scale,
        // i g < 2^30, so both terms stay 32 x 32 -> 64 products and the sum is only shifted
        const int32_t cell_scale = this->cell_scale(), cell_round = this->cell_round();
        for (int j = 0; j < H; ++j) {
            const int32_t i = sigmoid_gate(z[j]);
            const int32_t f = sigmoid_gate(z[H + j]);
            const int32_t g = tanh_gate(z[2 * H + j]);
            const int32_t o = sigmoid_gate(z[3 * H + j]);
            const int32_t c = shift_sat32(mul32x32(f, c_[j]) + mul32x32(i * g + cell_round, cell_scale), kQ15);
            c_[j] = c;
            h_[j] = sat16_32((o * tanh_cell(c, cell_frac_) + (1 << (kQ15 - 1))) >> kQ15);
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
    }

#ifdef TC_DSP
    // the same three stages by the Cortex-M4 loops of lstm_m4.cpp
    void step_m4(const int32_t x_q15[kInputs]) {
        ModelWorkspace& ws = m4_workspace();
        if (ws.blob != blob_) fill_workspace();
        RowPair* const gate_pairs = ws.pairs;
        RowPair* const head_pairs = ws.pairs + 2 * H;
        int32_t x[3 * kInputGroups] = {};  // zero past the last cable, as its weights
        for (int k = 0; k < kInputs; ++k) x[k] = x_q15[k];
#if TC_INPUT_GROUPS > 1
        const RowPass gates = {{x[0], x[1], x[2]}, gate_pairs, gate_pairs + 2 * H, {x[3], x[4], x[5]}, ws.more_u};
#else
        const RowPass gates = {{x[0], x[1], x[2]}, gate_pairs, gate_pairs + 2 * H};
#endif
        M4Loops<H>::gates(&gates, at<int16_t>(Layout::w_hh), h_);
        const CellConstants cells = {kSigmoidSegments.middle(), kTanhSegments.middle(), cell_scale(), cell_round()};
        M4Loops<H>::cells(gate_pairs, c_, c_ + H, &cells);
        const int seg = tanh_cell_segment(cell_frac_);
        const HiddenConstants hidden = {kSigmoidSegments.middle(), kTanhSegments.middle(), seg, (1 << seg) - 1,
                                        1 << (seg - 1), h_ + H};
        M4Loops<H>::hidden(gate_pairs, c_, h_, &hidden);
#if TC_INPUT_GROUPS > 1
        const RowPass head = {{0, 0, 0}, head_pairs, head_pairs + kHead / 2, {0, 0, 0}, nullptr};  // no input part
#else
        const RowPass head = {{0, 0, 0}, head_pairs, head_pairs + kHead / 2};  // no input part
#endif
        M4Loops<H>::head(&head, at<int16_t>(Layout::fc1_w), h_);
        for (int r = 0; r < kHead / 2; ++r) {
            a_[2 * r] = head_pairs[r].z[0];
            a_[2 * r + 1] = head_pairs[r].z[1];
        }
    }

    void fill_workspace() const {
        ModelWorkspace& ws = m4_workspace();
        fill_pairs(ws.pairs, 4 * H, Layout::lstm_frac, Layout::lstm_bias, kQ15 - kZFrac, at<int16_t>(Layout::w_ih));
        fill_pairs(ws.pairs + 2 * H, kHead, Layout::fc1_frac, Layout::fc1_bias, kQ15 - head_frac_, nullptr);
        ws.blob = blob_;
    }

    // the records of the M4 loops: each row's bias with its rounding, shift and input weights, two rows each
    void fill_pairs(RowPair* pairs, int rows, size_t frac_at, size_t bias_at, int frac_offset, const int16_t* u) const {
        const uint8_t* frac = at<uint8_t>(frac_at);
        const int64_t* bias = at<int64_t>(bias_at);
        for (int r = 0; r < rows; ++r) {
            RowPair& p = pairs[r / 2];
            const int q = r % 2;
            const int s = frac[r] + frac_offset;
            const uint64_t b = uint64_t(bias[r]) + (uint64_t(1) << (s - 1));
            p.bias[2 * q] = uint32_t(b);
            p.bias[2 * q + 1] = uint32_t(b >> 32);
            p.shift[2 * q] = uint8_t(s);
            p.shift[2 * q + 1] = uint8_t(32 - s);
            // input k of group g: RowPair::u for g = 0, else more_u; zero past the last cable
            for (int k = 0; k < 3 * kInputGroups; ++k) {
                const int16_t w = u && k < kInputs ? u[kInputs * r + k] : 0;
                if (k < 3) {
                    p.u[3 * q + k] = w;
                } else {
#if TC_INPUT_GROUPS > 1
                    if (u) m4_workspace().more_u[6 * (r / 2) + 3 * q + (k - 3)] = w;
#endif
                }
            }
            p.z[q] = 0;
        }
    }
#endif

    // Whether every sum of a matrix's rows, shifted, fits 32 bits, so step() may skip that check: |sum| <= |bias| +
    // kInputs * 2^15 * 2^18 (the gates' input part) + H * 2^30 (the part from h) < 2^kSumBits once |bias| <= 2^35,
    // and a shift of kSumBits - 31 or more then leaves < 2^31 (2^37 and 6 for three cables). Checked once per blob.
    static constexpr int sum_bits() {
        int bits = 36;
        while (kInputs * (int64_t(1) << 33) + H * (int64_t(1) << 30) + (int64_t(1) << 35) >= (int64_t(1) << bits)) ++bits;
        return bits;
    }
    static constexpr int kSumBits = sum_bits();
    bool rows_fit_32_bits(size_t frac_at, size_t bias_at, int rows, int frac_offset) const {
        const uint8_t* frac = at<uint8_t>(frac_at);
        const int64_t* bias = at<int64_t>(bias_at);
        static_assert(TC_CABLES != 3 || kSumBits == 37, "three cables: sums bounded by 2^37");
        for (int r = 0; r < rows; ++r) {
            const int s = frac[r] + frac_offset;
            if (s < kSumBits - 31 || s > 31 || bias[r] > (int64_t(1) << 35) || bias[r] < -(int64_t(1) << 35))
                return false;
        }
        return true;
    }

    const uint8_t* blob_ = nullptr;
    int cell_frac_ = kCellFracMin;
    int head_frac_ = 0;
    bool bounded_gates_ = false;
#ifdef TC_DSP
    bool m4_ = false;  // the blob's rows (gates and FC-32) are in the bounds of the M4 loops
#endif
    alignas(8) int16_t h_[H] = {};  // aligned for the word loads of dot16_rows2
    int32_t c_[H] = {};
    alignas(8) int16_t a_[kHead] = {};
};

}  // namespace tc
