// The firmware application on top of the core: modes, parameters, safety checks, the serial protocol, weight
// upload into flash, telemetry. Board ports (native SITL, STM32) call sample() at 20 kHz, tick() at the control
// rate and receive() for every serial byte, and implement BoardIo.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "framing.h"
#include "generated/limits.h"
#include "generated/protocol.h"
#include "pipeline.h"
#include "storage.h"
#include "weights.h"

namespace tc {

class BoardIo {
public:
    virtual void write_servos(const int32_t command_nm[kInputs]) = 0;
    // no pulses on any servo output: a hobby servo without pulses stops driving (goes limp). The App calls it
    // instead of write_servos every tick until it knows a home pose (see App::tick)
    virtual void servos_off() = 0;
    virtual void serial_write(const uint8_t* data, size_t len) = 0;
    virtual uint32_t cycle_count() = 0;  // free-running counter for the loop-time figure, at AppConfig::cycle_hz
};

struct AppConfig {
    uint16_t control_rate_hz;
    uint32_t sample_rate_hz;
    uint32_t firmware_version;
    const uint8_t* default_weights;  // compiled in, used when flash holds none
    size_t default_weights_len;
    uint16_t adc_max;  // the converter's full scale, counts: the default railed-high threshold sits just below it
    uint32_t cycle_hz;  // what BoardIo::cycle_count counts per second (0: no counter), reported in hello_reply
};

// Persisted parameters (one flash record); version bumps when the layout changes. Version 3 appended the railed
// thresholds to version 2's record, version 4 the gauges_set flag to version 3's; boot() reads both older records
// (kParamsV2Bytes, kParamsV3Bytes; the missing fields then default, see load_stored_params).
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
    // 1 once a set_params of the motion group (which carries the home pose) made these: a record stored by a
    // gauge calibration alone holds the default home, which is no home of this robot (version 2: reserved, 0)
    uint8_t has_home;
    uint16_t overrun_limit;  // fault after this many control overruns; 0: never
    int32_t slack_mN;        // a cable below it for kSlackMs is slack; 0: never
    // the gauges (set_params' gauge group): tension (mN) = gain_q16 x (filtered - offset_q16), Q16 each
    int32_t gain_q16[kInputs];     // mN per ADC count
    int32_t offset_q16[kInputs];   // the filtered reading at zero tension, ADC counts
    uint16_t rail_low_counts[kInputs];   // a raw sample below it is railed low (0: never)
    uint16_t rail_high_counts[kInputs];  // at or above it, railed high
    // 1 once a set_params of the gauge group or a tare made the gauge fields: until then they are the compiled-in
    // nominal amplifier, no calibration of this robot, and compliant mode is refused (status uncalibrated)
    uint8_t gauges_set;
    uint8_t reserved[3];
};

inline constexpr size_t kParamsV2Bytes = offsetof(Params, rail_low_counts);  // the version 2 record
inline constexpr size_t kParamsV3Bytes = offsetof(Params, gauges_set);       // the version 3 record

Params default_params(uint16_t control_rate_hz, uint16_t adc_max);

class App {
public:
    static constexpr uint32_t kParamsVersion = 4;
    static constexpr int kQueueTicks = 128;
    static constexpr int kRailedSamples = limits::kRailedSamples;
    static constexpr int kSlackMs = limits::kSlackMs;
    // Speed of the moves the firmware makes on its own: idle's move to the home pose (a new home, the end of
    // another mode). At most the speed parameter (max_step_nm). See App::tick for the power-on reasoning.
    static constexpr int32_t kRampSpeed_nm_s = limits::kRampSpeedNmS;

    // Flash may be written (erased, programmed) only in these modes. A sector erase stalls the STM32F4's CPU
    // for up to 2 s (a 128 KB weight sector; 16 KB parameter sectors take up to 0.5 s) and byte programming 16 us
    // a byte: no control tick, no over-tension or sensor check runs meanwhile while the servos hold their last
    // pulse. Idle (at home, controller off) and fault (released to home) can afford it; compliant (the
    // controller), collect (host-driven motion) and hold (a pose the host left, maybe under load) cannot.
    static constexpr bool flash_writable(msg::Mode mode) {
        return mode == msg::Mode::idle || mode == msg::Mode::fault;
    }

    App(BoardIo& io, Flash& flash, const StorageLayout& layout, const AppConfig& config);

    void boot();
    void sample(const uint16_t raw[kInputs]);
    void tick();
    void receive(uint8_t byte);
    // the board saw a control tick start late (its samples overwritten); counted, and past the limit a fault
    void overrun();

    msg::Mode mode() const { return mode_; }
    msg::Servo servo() const { return servo_; }
    uint16_t faults() const { return faults_; }
    int hidden() const { return hidden_; }
    const uint8_t* model_id() const { return info_.model_id; }
    // each weight slot's msg::Slot as found at boot (updated by an upload's begin and activation)
    const uint8_t* weight_slots() const { return weight_slots_; }
    const Params& params() const { return params_; }  // in force
    // collect mode with nothing queued: a lock-stepped port (SITL) waits for the host before ticking
    bool starved() const { return mode_ == msg::Mode::collect && queued_ == 0; }
    const TickOutput& last() const { return last_; }
    uint32_t ticks() const { return tick_; }
    uint32_t bad_frames() const { return deframer_.bad_frames() + bad_payloads_; }

private:
    // The flash as the App's Storage sees it: erase and program go through only while flash_writable(mode).
    // The message handlers refuse flash work in the other modes themselves (status busy); this is the backstop
    // for any path that reaches the storage.
    class GuardedFlash : public Flash {
    public:
        GuardedFlash(Flash& flash, const msg::Mode& mode) : flash_(flash), mode_(mode) {}
        size_t sector_size(size_t sector) const override { return flash_.sector_size(sector); }
        size_t sector_offset(size_t sector) const override { return flash_.sector_offset(sector); }
        size_t sector_count() const override { return flash_.sector_count(); }
        bool erase(size_t sector) override { return flash_writable(mode_) && flash_.erase(sector); }
        bool program(size_t addr, const uint8_t* data, size_t len) override {
            return flash_writable(mode_) && flash_.program(addr, data, len);
        }
        const uint8_t* read(size_t addr) const override { return flash_.read(addr); }

    private:
        Flash& flash_;
        const msg::Mode& mode_;
    };

    template <typename F>
    void with_pipeline(F&& f) {
        if (hidden_ == 32) f(p32_);
        if (hidden_ == 64) f(p64_);
    }
    bool bind_weights(const uint8_t* blob, size_t len);
    void survey_weight_slots(int running, const bool rejected[2]);
    void apply_params();
    // the newest stored parameter record, a version 2 or 3 one read as version 4; false when none is usable
    bool load_stored_params(Params* out) const;
    void reset_pipeline(const int32_t setpoint[kInputs]);
    void enter(msg::Mode mode);
    int32_t ramp_step_nm() const;
    void update_servo_state();
    void latch_fault(uint16_t fault);
    void handle_frame();
    msg::Status handle_set_params(const msg::SetParams& m);
    template <typename M>
    void send(const M& m);
    void ack(uint8_t type, uint8_t seq, msg::Status status);
    void send_hello();
    void send_telemetry();

    BoardIo& io_;
    GuardedFlash flash_;  // before storage_, which keeps a reference to it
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
    bool homed_ = false;  // a home pose is stored or was set since power-on: until then no servo pulses
    msg::Servo servo_ = msg::Servo::off;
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
    // consecutive railed raw samples per cable, each end, counted up to kRailedSamples
    int railed_low_[kInputs] = {};
    int railed_high_[kInputs] = {};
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
