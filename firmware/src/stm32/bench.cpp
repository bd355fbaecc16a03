// Entry points of the QEMU image for `host bench firmware`, which calls them one at a time in an instruction-
// counting Cortex-M4 emulator (host/cortex_m.py) without booting the image. They drive the same App and pipeline
// code the boards run, compiled with the same flags. Not linked into the board images.
#ifdef TC_BOARD_QEMU

#include <new>
#include <stdint.h>

#include "app.h"
#include "firmware_identity.h"

namespace {

class BenchIo : public tc::BoardIo {
public:
    void write_servos(const int32_t*) override {}
    void servos_off() override {}
    void serial_write(const uint8_t* data, size_t len) override {  // the frame is built; the bytes go nowhere
        sink_ += len ? data[len - 1] : 0;
    }
    uint32_t cycle_count() override { return 0; }
    volatile uint32_t sink_ = 0;
};

BenchIo g_bench_io;
tc::SimFlash<1024, 4> g_bench_flash;
constexpr tc::StorageLayout kBenchLayout = {{2, 3}, 1, {0, 1}};
alignas(tc::App) uint8_t g_bench_app[sizeof(tc::App)];
tc::App* g_app = nullptr;
tc::CompliancePipeline<32> g_p32;
tc::CompliancePipeline<64> g_p64;
int g_hidden = 0;
tc::TensionModel<32> g_m32;  // stand-alone models, stepped with given commands
tc::TensionModel<64> g_m64;

template <int H>
void step_model(tc::TensionModel<H>& model, const int32_t* q_nm, int32_t* out) {
    model.step(q_nm, out);
    for (int j = 0; j < H; ++j) {
        out[tc::kOutputs + j] = model.hidden_state()[j];
        out[tc::kOutputs + H + j] = model.cell_state()[j];
    }
}

}  // namespace

// kept by the linker script (KEEP .text.bench) though nothing in the image calls them
#define TC_BENCH_ENTRY __attribute__((used, section(".text.bench")))

extern "C" {

// Boots an App at `control_rate_hz` whose compiled-in weights are `blob`, into compliant mode (the parameters
// are stored in its flash first, as `host upload` would), and binds the stand-alone pipelines to the same blob
// with the host's calibration and controller settings: pipeline[13] = gain_q16[3], offset_q16[3], lambda_mN[3],
// control gain_q16, max_step_nm, q_min_nm, q_max_nm. Returns the LSTM size, or 0 for a bad blob.
TC_BENCH_ENTRY int tc_bench_init(const uint8_t* blob, uint32_t len, uint32_t control_rate_hz,
                                 const int32_t* pipeline) {
    tc::BlobInfo info;
    if (tc::check_blob(blob, len, &info) != tc::BlobStatus::ok) return 0;
    tc::Params params = tc::default_params(uint16_t(control_rate_hz), 4095);
    params.boot_mode = uint8_t(tc::msg::Mode::compliant);
    params.has_home = 1;  // as a set_params with a home would have stored it
    params.gauges_set = 1;  // and a calibration the gauges
    tc::Storage(g_bench_flash, kBenchLayout).save_params(reinterpret_cast<const uint8_t*>(&params), sizeof(params));
    const tc::AppConfig config = {uint16_t(control_rate_hz), uint32_t(tc::limits::kSampleRateHz), kFirmwareVersion,
                                  blob, len, 4095, 0};
    g_app = new (g_bench_app) tc::App(g_bench_io, g_bench_flash, kBenchLayout, config);
    g_app->boot();
    tc::Calibration cal = {};
    tc::DeadbandParams control = {};
    // pipeline: gains, offsets and deadbands (kInputs words each), then gain, max step, travel
    constexpr int n = tc::kInputs;
    int32_t home[n];
    for (int k = 0; k < n; ++k) {
        cal.gain_q16[k] = pipeline[k];
        cal.offset_q16[k] = pipeline[n + k];
        control.lambda_mN[k] = pipeline[2 * n + k];
        home[k] = params.home_nm[k];
    }
    control.gain_q16 = pipeline[3 * n];
    control.max_step_nm = pipeline[3 * n + 1];
    control.q_min_nm = pipeline[3 * n + 2];
    control.q_max_nm = pipeline[3 * n + 3];
    g_hidden = info.hidden;
    if (g_hidden == 32) {
        g_p32.bind(blob, info);
        g_p32.reset(cal, control, home);
    } else {
        g_p64.bind(blob, info);
        g_p64.reset(cal, control, home);
    }
    return g_app->mode() == tc::msg::Mode::compliant ? g_hidden : -1;
}

// one 20 kHz sample through the application (railed-sensor check, tare, filter)
TC_BENCH_ENTRY void tc_bench_app_sample(const uint16_t* raw) { g_app->sample(raw); }

// one control tick of the application: mode logic, pipeline, safety checks, telemetry frame
TC_BENCH_ENTRY void tc_bench_app_tick() { g_app->tick(); }

// the pipeline alone: F_int (LSTM step when step_model), F_ext and the deadband controller
TC_BENCH_ENTRY void tc_bench_pipeline_tick(const int32_t* setpoint_nm, int step_model, int32_t* out) {
    tc::TickOutput o = {};
    if (g_hidden == 32) g_p32.tick(setpoint_nm, true, &o, step_model != 0);
    if (g_hidden == 64) g_p64.tick(setpoint_nm, true, &o, step_model != 0);
    for (int k = 0; k < tc::kInputs; ++k) out[k] = o.command_nm[k];
}

TC_BENCH_ENTRY void tc_bench_pipeline_sample(const uint16_t* raw) {
    if (g_hidden == 32) g_p32.sample(raw);
    if (g_hidden == 64) g_p64.sample(raw);
}

TC_BENCH_ENTRY uint32_t tc_bench_faults() { return g_app->faults(); }

// binds the stand-alone model of the blob's size to it; returns the LSTM size, or 0 for a bad blob
TC_BENCH_ENTRY int tc_bench_model_bind(const uint8_t* blob, uint32_t len) {
    tc::BlobInfo info;
    if (tc::check_blob(blob, len, &info) != tc::BlobStatus::ok) return 0;
    if (info.hidden == 32) g_m32.bind(blob, info);
    if (info.hidden == 64) g_m64.bind(blob, info);
    return info.hidden;
}

// one step of the stand-alone LSTM-`hidden` with the commands q_nm[3]: out = F_int[3], h[H], c[H]
TC_BENCH_ENTRY void tc_bench_model_step(int hidden, const int32_t* q_nm, int32_t* out) {
    if (hidden == 32) step_model(g_m32, q_nm, out);
    if (hidden == 64) step_model(g_m64, q_nm, out);
}
}

#endif
