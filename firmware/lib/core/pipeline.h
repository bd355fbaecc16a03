// One control tick of active compliance: filtered tensions, F_int and the deadband from the model, F_ext = F_meas -
// F_int, the deadband law.
#pragma once

#include <stdint.h>

#include "deadband.h"
#include "filter.h"
#include "lstm.h"

namespace tc {

struct TickOutput {
    int32_t tension_mN[kInputs];  // measured, calibrated
    int32_t f_int_mN[kInputs];    // predicted unloaded tension for the command applied this tick
    int32_t f_ext_mN[kInputs];    // measured minus predicted
    int32_t command_nm[kInputs];  // the command for the next tick
    int32_t lambda_mN[kInputs];   // the deadband this tick: the parameters' where set, else the model's
    int32_t at_region_boundary;   // 1 when the region guard held a cable's move this tick (compliant mode)
    int32_t outside_band;         // 1 when a cable's tension was outside the model's trained band (compliant mode)
};

template <int H>
class CompliancePipeline {
public:
    void bind(const uint8_t* blob, const BlobInfo& info) {
        model_.bind(blob, info);
        region_ = info.region;  // the model's own: where its predictions were trained
        for (int k = 0; k < kInputs; ++k) {
            band_.lo_mN[k] = info.band_lo_mN[k];
            band_.hi_mN[k] = info.band_hi_mN[k];
        }
    }

    void reset(const Calibration& cal, const DeadbandParams& control, const int32_t first_setpoint_nm[kInputs]) {
        cal_ = cal;
        control_ = control;
        model_.reset();
        controller_.reset();
        primed_ = false;
        for (int k = 0; k < kInputs; ++k) f_int_mN_[k] = 0;
        for (int k = 0; k < kInputs; ++k) model_lambda_mN_[k] = 0;
        for (int k = 0; k < kInputs; ++k)
            command_nm_[k] = int32_t(clamp64(first_setpoint_nm[k], control.q_min_nm, control.q_max_nm));
    }

    // every 20 kHz ADC sample
    void sample(const uint16_t raw[kInputs]) {
        if (!primed_) {
            filter_.prime(raw);
            primed_ = true;
        }
        filter_.sample(raw);
    }

    // every control tick; compliant: the deadband controller adds its offset, else the setpoint is followed.
    // step_model: run the LSTM this tick (it runs at its training rate; F_int is held in between);
    // take_up: the controller's slack cables (DeadbandController::step)
    void tick(const int32_t setpoint_nm[kInputs], bool compliant, TickOutput* out, bool step_model = true,
              const bool* take_up = nullptr) {
        if (step_model) model_.step(command_nm_, f_int_mN_, model_lambda_mN_);
        for (int k = 0; k < kInputs; ++k) out->f_int_mN[k] = f_int_mN_[k];
        for (int k = 0; k < kInputs; ++k) {
            out->tension_mN[k] = cal_.tension_mN(k, filter_.state(k));
            out->f_ext_mN[k] = sat32(int64_t(out->tension_mN[k]) - out->f_int_mN[k]);
            out->lambda_mN[k] = control_.lambda_mN[k] > 0 ? control_.lambda_mN[k] : model_lambda_mN_[k];
        }
        out->at_region_boundary = 0;
        out->outside_band = 0;
        if (compliant) {
            const int32_t guards = controller_.step(control_, region_, band_, out->lambda_mN, out->tension_mN,
                                                    setpoint_nm, out->f_ext_mN, command_nm_, take_up);
            out->at_region_boundary = (guards & kGuardRegion) ? 1 : 0;
            out->outside_band = (guards & kGuardBand) ? 1 : 0;
        } else {
            controller_.reset();
            for (int k = 0; k < kInputs; ++k)
                command_nm_[k] = int32_t(clamp64(setpoint_nm[k], control_.q_min_nm, control_.q_max_nm));
        }
        for (int k = 0; k < kInputs; ++k) out->command_nm[k] = command_nm_[k];
    }

    Calibration& calibration() { return cal_; }
    int32_t filtered_q16(int ch) const { return filter_.state(ch); }  // the filtered raw reading, counts Q16
    DeadbandParams& control() { return control_; }
    const TensionModel<H>& model() const { return model_; }

private:
    TensionFilter filter_;
    Calibration cal_ = {};
    DeadbandParams control_ = {};
    Region region_ = {};
    TensionBand band_ = {};
    TensionModel<H> model_;
    DeadbandController controller_;
    int32_t command_nm_[kInputs] = {};
    int32_t f_int_mN_[kInputs] = {};
    int32_t model_lambda_mN_[kInputs] = {};  // held with F_int between model steps
    bool primed_ = false;
};

}  // namespace tc
