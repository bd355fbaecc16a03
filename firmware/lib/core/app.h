// The firmware application on top of the core: modes, parameters, safety checks, the serial protocol, weight
// upload into flash, telemetry. Board ports (native SITL, STM32) call sample() at 20 kHz, tick() at the control
// rate and receive() for every serial byte, and implement BoardIo.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "framing.h"
#include "generated/protocol.h"
#include "pipeline.h"
#include "storage.h"
#include "weights.h"

namespace tc {

class BoardIo {
public:
    virtual void write_servos(const int32_t command_nm[kInputs]) = 0;
    virtual void serial_write(const uint8_t* data, size_t len) = 0;
    virtual uint32_t cycle_count() = 0;  // free-running counter for the loop-time figure
};

struct AppConfig {
    uint16_t control_rate_hz;
    uint32_t sample_rate_hz;
    uint32_t firmware_version;
    const uint8_t* default_weights;  // compiled in, used when flash holds none
    size_t default_weights_len;
    uint16_t adc_max;  // a reading at 0 or at adc_max is railed
};

// Persisted parameters (one flash record); version bumps when the layout changes.
struct Params {
    uint32_t version;
    int32_t lambda_mN[kInputs];  // 0: the model's own deadband
    int32_t beta_gain_q16;
    int32_t max_step_nm;
    int32_t q_min_nm, q_max_nm;
    int32_t home_nm[kInputs];
    int32_t max_tension_mN;
    uint16_t deadline_ticks;
    uint16_t telemetry_divider;
    uint8_t boot_mode;
    uint8_t reserved;
    uint16_t overrun_limit;  // fault after this many control overruns; 0: never
    int32_t slack_mN;        // a cable below it for kSlackMs is slack; 0: never
    int32_t gain_q16[kInputs];
    int32_t offset_q16[kInputs];
};

Params default_params(uint16_t control_rate_hz);

class App {
public:
    static constexpr uint32_t kParamsVersion = 2;
    static constexpr int kQueueTicks = 128;
    static constexpr int kRailedSamples = 200;  // 10 ms at 20 kHz
    static constexpr int kSlackMs = 50;

    App(BoardIo& io, Flash& flash, const StorageLayout& layout, const AppConfig& config);

    void boot();
    void sample(const uint16_t raw[kInputs]);
    void tick();
    void receive(uint8_t byte);
    // the board saw a control tick start late (its samples overwritten); counted, and past the limit a fault
    void overrun();

    msg::Mode mode() const { return mode_; }
    uint16_t faults() const { return faults_; }
    int hidden() const { return hidden_; }
    const uint8_t* model_id() const { return info_.model_id; }
    // each weight slot's msg::Slot as found at boot (updated by an upload's begin and activation)
    const uint8_t* weight_slots() const { return weight_slots_; }
    // collect mode with nothing queued: a lock-stepped port (SITL) waits for the host before ticking
    bool starved() const { return mode_ == msg::Mode::collect && queued_ == 0; }
    const TickOutput& last() const { return last_; }
    uint32_t ticks() const { return tick_; }
    uint32_t bad_frames() const { return deframer_.bad_frames() + bad_payloads_; }

private:
    template <typename F>
    void with_pipeline(F&& f) {
        if (hidden_ == 32) f(p32_);
        if (hidden_ == 64) f(p64_);
    }
    bool bind_weights(const uint8_t* blob, size_t len);
    void survey_weight_slots(int running, const bool rejected[2]);
    void apply_params();
    void reset_pipeline(const int32_t setpoint[kInputs]);
    void enter(msg::Mode mode);
    void latch_fault(uint16_t fault);
    void handle_frame();
    msg::Status handle_set_params(const msg::SetParams& m);
    template <typename M>
    void send(const M& m);
    void ack(uint8_t type, uint8_t seq, msg::Status status);
    void send_hello();
    void send_telemetry();

    BoardIo& io_;
    Storage storage_;
    AppConfig config_;
    Params params_;
    BlobInfo info_;
    int hidden_ = 0;
    uint8_t weight_slots_[2] = {};
    int model_divider_ = 1;
    CompliancePipeline<32> p32_;
    CompliancePipeline<64> p64_;
    DeadbandParams control_ = {};
    Calibration cal_ = {};

    msg::Mode mode_ = msg::Mode::idle;
    uint16_t faults_ = 0;
    uint32_t tick_ = 0;
    int32_t setpoint_[kInputs] = {};
    int32_t compliant_setpoint_[kInputs] = {};
    TickOutput last_ = {};
    uint32_t since_command_ = 0;
    uint16_t overruns_ = 0;
    uint32_t loop_cycles_ = 0;
    uint32_t telemetry_count_ = 0;

    int32_t queue_[kQueueTicks][kInputs] = {};
    int queue_head_ = 0, queued_ = 0;
    uint16_t inject_[kQueueTicks][kInputs] = {};
    int inject_head_ = 0, injected_ = 0, inject_sample_ = 0;
    int samples_per_tick_ = 1;
    int railed_[kInputs] = {};
    uint32_t slack_ticks_[kInputs] = {};
    Tare tare_;
    bool taring_ = false;

    uint32_t upload_crc_ = 0;
    Deframer deframer_;
    uint32_t bad_payloads_ = 0;
    uint8_t tx_seq_ = 0;
    int last_reliable_type_ = -1, last_reliable_seq_ = -1;
    uint8_t last_status_ = 0;
};

}  // namespace tc
