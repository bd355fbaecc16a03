// The firmware application: modes, safety, protocol, storage, telemetry.
#include "app.h"

namespace tc {

Params default_params(uint16_t control_rate_hz, uint16_t adc_max) {
    Params p = {};
    p.version = App::kParamsVersion;
    // beta in um/s per N is nm/s per mN: as nm per tick per mN in Q16
    p.beta_gain_q16 = int32_t((int64_t(limits::kBetaUmSPerN) << kControlGainFrac) / control_rate_hz);
    p.max_step_nm = int32_t(limits::kMaxSpeedNmS / control_rate_hz);
    p.q_min_nm = limits::kTravelMinNm;
    p.q_max_nm = limits::kTravelMaxNm;
    for (int k = 0; k < kInputs; ++k) {
        p.home_nm[k] = limits::kHomeNm;
        p.gain_q16[k] = 20 << kGainFrac;        // 50 counts per N: the simulator's nominal amplifier
        p.offset_q16[k] = 200 << kFilterFrac;  // its nominal zero
        // low: a reading of 0, as before (it latches only in collect and compliant, so an amplifier whose zero
        // is 0 V can be brought up and calibrated in idle); high: ~1.6 % below full scale, where an amplifier
        // with a rail-to-rail output saturates (before, only full scale itself)
        p.rail_low_counts[k] = 1;
        p.rail_high_counts[k] = uint16_t(adc_max - (adc_max + 1) / 64);
    }
    p.max_tension_mN = limits::kMaxTensionMn;
    const int32_t deadline_ticks = limits::kDeadlineMs * control_rate_hz / 1000;
    p.deadline_ticks = uint16_t(deadline_ticks > 0 ? deadline_ticks : 1);  // set_params refuses 0
    p.telemetry_divider = 1;
    p.boot_mode = uint8_t(msg::Mode::idle);
    p.overrun_limit = uint16_t(limits::kOverrunLimit);
    p.slack_mN = limits::kSlackMn;
    p.gauges_set = 0;
    return p;
}

App::App(BoardIo& io, Flash& flash, const StorageLayout& layout, const AppConfig& config)
    : io_(io), flash_(flash, mode_), storage_(flash_, layout), config_(config) {
    samples_per_tick_ = int(config.sample_rate_hz / config.control_rate_hz);
    if (samples_per_tick_ < 1) samples_per_tick_ = 1;
}

bool App::bind_weights(const uint8_t* blob, size_t len) {
    BlobInfo info;
    if (!blob || check_blob(blob, len, &info) != BlobStatus::ok) return false;
    info_ = info;
    hidden_ = info.hidden;
    // the LSTM steps at its training rate; the control loop may run faster (F_int held in between)
    model_divider_ = info.model_rate_hz && config_.control_rate_hz % info.model_rate_hz == 0
                         ? int(config_.control_rate_hz / info.model_rate_hz) : 1;
    with_pipeline([&](auto& p) { p.bind(blob, info); });
    return true;
}

void App::survey_weight_slots(int running, const bool rejected[2]) {
    for (int s = 0; s < 2; ++s) {
        msg::Slot state = msg::Slot::empty;
        switch (storage_.inspect_weight_slot(s)) {
            case Storage::SlotContent::erased: state = msg::Slot::empty; break;
            case Storage::SlotContent::activated:
                state = s == running ? msg::Slot::running : rejected[s] ? msg::Slot::rejected : msg::Slot::valid;
                break;
            case Storage::SlotContent::unactivated: state = msg::Slot::unactivated; break;
            case Storage::SlotContent::data_without_header: state = msg::Slot::interrupted; break;
            case Storage::SlotContent::damaged: state = msg::Slot::damaged; break;
        }
        weight_slots_[s] = uint8_t(state);
    }
}

void App::apply_params() {
    for (int k = 0; k < kInputs; ++k) {
        control_.lambda_mN[k] = params_.lambda_mN[k];  // 0: the pipeline takes the model's deadband of each tick
        cal_.gain_q16[k] = params_.gain_q16[k];
        cal_.offset_q16[k] = params_.offset_q16[k];
    }
    control_.gain_q16 = params_.beta_gain_q16;
    control_.max_step_nm = params_.max_step_nm;
    control_.q_min_nm = params_.q_min_nm;
    control_.q_max_nm = params_.q_max_nm;
    with_pipeline([&](auto& p) {
        p.calibration() = cal_;
        p.control() = control_;
    });
}

bool App::load_stored_params(Params* out) const {
    const size_t len = storage_.params_length();
    if (len != sizeof(Params) && len != kParamsV2Bytes) return false;
    Params p = default_params(config_.control_rate_hz, config_.adc_max);  // the fields a shorter record lacks
    if (!storage_.load_params(reinterpret_cast<uint8_t*>(&p), len)) return false;
    if (len == kParamsV2Bytes || len == kParamsV3Bytes) {
        if (p.version != (len == kParamsV2Bytes ? 2u : 3u)) return false;
        if (p.version == 2) p.has_home = 1;  // every version 2 record was stored by a set_params, which carried a home
        // an older record does not say whether its gauges were calibrated: they were unless they are still the
        // compiled-in nominal amplifier
        const Params nominal = default_params(config_.control_rate_hz, config_.adc_max);
        p.gauges_set = 0;
        for (int k = 0; k < kInputs; ++k)
            if (p.gain_q16[k] != nominal.gain_q16[k] || p.offset_q16[k] != nominal.offset_q16[k]) p.gauges_set = 1;
        p.version = kParamsVersion;
    } else if (p.version != kParamsVersion) {
        return false;
    }
    *out = p;
    return true;
}

void App::reset_pipeline(const int32_t setpoint[kInputs]) {
    with_pipeline([&](auto& p) { p.reset(cal_, control_, setpoint); });
    for (int k = 0; k < kInputs; ++k) {
        setpoint_[k] = setpoint[k];
        // the pose the servos are at: hold and idle's ramp start from it (hold at boot held 0 mm before)
        last_.command_nm[k] = int32_t(clamp64(setpoint[k], params_.q_min_nm, params_.q_max_nm));
    }
}

void App::boot() {
    params_ = default_params(config_.control_rate_hz, config_.adc_max);
    Params stored;
    // Power-on without position feedback: the firmware cannot know where a servo is, and a servo's first pulse
    // drives it there at the servo's own full speed. So the first pulse is the stored home, the pose the robot
    // was parked at when the parameters were saved (idle holds it): a robot parked at home does not move. A
    // board with no stored parameters knows no home for this robot (the default home is the simulator's), so it
    // sends no pulses at all (servo off, only idle allowed) until set_params gives one. Moves the firmware then
    // makes on its own run at the ramp speed (tick).
    // A record stored by a gauge calibration alone carries its calibration but no home (has_home 0).
    const bool loaded = load_stored_params(&stored);
    if (loaded) params_ = stored;
    homed_ = loaded && stored.has_home;
    // the newest complete model; if the model check refuses it, the other slot's older one; else the compiled-in
    size_t len = 0;
    int slot = -1, running = -1;
    bool rejected[2] = {false, false};
    const uint8_t* blob = storage_.active_weights(&len, &slot);
    if (bind_weights(blob, len)) {
        running = slot;
    } else if (blob) {
        rejected[slot] = true;
        const uint8_t* older = storage_.slot_weights(1 - slot, &len);
        if (bind_weights(older, len))
            running = 1 - slot;
        else if (older)
            rejected[1 - slot] = true;
    }
    if (running < 0) bind_weights(config_.default_weights, config_.default_weights_len);
    survey_weight_slots(running, rejected);
    apply_params();
    reset_pipeline(params_.home_nm);
    for (int k = 0; k < kInputs; ++k) compliant_setpoint_[k] = params_.home_nm[k];
    enter(msg::Mode(params_.boot_mode));
    update_servo_state();
}

int32_t App::ramp_step_nm() const {
    const int32_t ramp = int32_t(kRampSpeed_nm_s / config_.control_rate_hz);
    const int32_t step = ramp < params_.max_step_nm ? ramp : params_.max_step_nm;
    return step > 0 ? step : 1;  // a stored record of an older firmware may allow a speed of 0
}

void App::update_servo_state() {
    bool away = false;
    for (int k = 0; k < kInputs; ++k) away = away || last_.command_nm[k] != params_.home_nm[k];
    servo_ = !homed_ ? msg::Servo::off : mode_ == msg::Mode::idle && away ? msg::Servo::ramp : msg::Servo::on;
}

void App::enter(msg::Mode mode) {
    if (mode == msg::Mode::compliant && hidden_ == 0) {
        faults_ |= msg::kFault_weights;
        mode = msg::Mode::idle;
    }
    if (mode == msg::Mode::compliant && !params_.gauges_set) mode = msg::Mode::idle;  // a boot mode: hello says why
    // the pose commanded last (reset_pipeline sets it at boot, so it is always one; 0 nm is a pose like any other)
    if (mode == msg::Mode::compliant)
        for (int k = 0; k < kInputs; ++k) compliant_setpoint_[k] = last_.command_nm[k];
    if (mode == msg::Mode::collect) {
        queued_ = 0;
        queue_head_ = 0;
    }
    // a tare still averaging ends unfinished: its offsets would step the tensions the motion now follows
    if (mode == msg::Mode::collect || mode == msg::Mode::compliant) taring_ = false;
    since_command_ = 0;
    mode_ = mode;
}

void App::overrun() {
    if (overruns_ < 0xFFFF) ++overruns_;
    if (params_.overrun_limit && overruns_ >= params_.overrun_limit) latch_fault(msg::kFault_overrun);
}

void App::latch_fault(uint16_t fault) {
    faults_ |= fault;
    mode_ = msg::Mode::fault;
}

void App::sample(const uint16_t raw[kInputs]) {
    uint16_t value[kInputs];
    const uint16_t* use = raw;
    if (injected_ > 0) {  // hardware-in-the-loop: the host's level with a fixed dither (see messages.toml)
        for (int k = 0; k < kInputs; ++k)
            value[k] = uint16_t((inject_[inject_head_][k] + (16 * inject_sample_) / samples_per_tick_) >> 4);
        use = value;
        ++inject_sample_;
    }
    for (int k = 0; k < kInputs; ++k) {  // counted up to the limit, so a gauge railed low in idle cannot overflow
        const bool low = use[k] < params_.rail_low_counts[k], high = use[k] >= params_.rail_high_counts[k];
        railed_low_[k] = low ? (railed_low_[k] < kRailedSamples ? railed_low_[k] + 1 : kRailedSamples) : 0;
        railed_high_[k] = high ? (railed_high_[k] < kRailedSamples ? railed_high_[k] + 1 : kRailedSamples) : 0;
    }
    if (taring_ && tare_.add(use)) {
        for (int k = 0; k < kInputs; ++k) params_.offset_q16[k] = tare_.offset_q16(k);
        params_.gauges_set = 1;
        taring_ = false;
        apply_params();
    }
    with_pipeline([&](auto& p) { p.sample(use); });
}

void App::tick() {
    const uint32_t start = io_.cycle_count();
    if (injected_ > 0) {
        inject_head_ = (inject_head_ + 1) % kQueueTicks;
        --injected_;
        inject_sample_ = 0;
    }
    // railed high: in every mode. Railed low: where motion follows the gauges; in idle and hold the servos do not,
    // and an amplifier whose zero is 0 V reads there unloaded (a dead gauge reads the same: collect and
    // compliant latch the fault on it)
    const bool follows_gauges = mode_ == msg::Mode::collect || mode_ == msg::Mode::compliant;
    for (int k = 0; k < kInputs; ++k)
        if (railed_high_[k] >= kRailedSamples || (follows_gauges && railed_low_[k] >= kRailedSamples))
            latch_fault(msg::kFault_sensor);

    // the setpoint this tick, by mode
    switch (mode_) {
        case msg::Mode::collect:
            if (queued_ > 0) {
                for (int k = 0; k < kInputs; ++k) setpoint_[k] = queue_[queue_head_][k];
                queue_head_ = (queue_head_ + 1) % kQueueTicks;
                --queued_;
            } else if (++since_command_ > params_.deadline_ticks) {
                faults_ |= msg::kFault_deadline;
                mode_ = msg::Mode::hold;
            }
            break;
        case msg::Mode::compliant:
            for (int k = 0; k < kInputs; ++k) setpoint_[k] = compliant_setpoint_[k];
            break;
        case msg::Mode::hold:
            for (int k = 0; k < kInputs; ++k) setpoint_[k] = last_.command_nm[k];
            break;
        case msg::Mode::idle:
            // the firmware's own move, to the home pose: at the ramp speed. Before, idle jumped to home at the
            // servos' full speed (a new home, the end of a compliant run or a collection).
            for (int k = 0; k < kInputs; ++k) {
                const int64_t step = ramp_step_nm();
                const int64_t d = int64_t(params_.home_nm[k]) - last_.command_nm[k];
                setpoint_[k] = int32_t(last_.command_nm[k] + clamp64(d, -step, step));
            }
            break;
        case msg::Mode::fault:  // released to the home pose at once: the safety response, not a ramp
            for (int k = 0; k < kInputs; ++k) setpoint_[k] = params_.home_nm[k];
            break;
    }
    const bool compliant = mode_ == msg::Mode::compliant;
    // slack: a cable near zero tension for kSlackMs is reported (until clear_fault); compliant mode takes it up
    // at the rate limit until its tension is back. A collection only reports it: the host reacts (its tension
    // band's back-off), and holding there stalled collections whose exploration touches low tension for a moment.
    const uint32_t slack_period = uint32_t(kSlackMs) * config_.control_rate_hz / 1000;
    const uint32_t slack_after = slack_period > 0 ? slack_period : 1;
    bool take_up[kInputs];
    for (int k = 0; k < kInputs; ++k) take_up[k] = slack_ticks_[k] >= slack_after;
    if (hidden_ != 0) {
        const bool step_model = tick_ % uint32_t(model_divider_) == 0;
        with_pipeline([&](auto& p) { p.tick(setpoint_, compliant, &last_, step_model, take_up); });
    } else {
        for (int k = 0; k < kInputs; ++k)
            last_.command_nm[k] = int32_t(clamp64(setpoint_[k], params_.q_min_nm, params_.q_max_nm));
    }
    // the region guard held a move at the edge of the model's training data: reported until clear_fault, like
    // slack; not a fault of the mode, which stays compliant and can still move back inside
    if (compliant && last_.at_region_boundary) faults_ |= msg::kFault_region;
    // a cable's tension outside the band the model was trained in: its moves further out are refused (the band
    // guard); reported until clear_fault, the mode stays, as for the region
    if (compliant && last_.outside_band) faults_ |= msg::kFault_band;
    // safety: any cable above the safe tension releases to the home pose in this same tick, and latches
    for (int k = 0; k < kInputs; ++k)
        if (last_.tension_mN[k] > params_.max_tension_mN) latch_fault(msg::kFault_over_tension);
    for (int k = 0; k < kInputs; ++k) {
        const bool low = params_.slack_mN > 0 && last_.tension_mN[k] < params_.slack_mN;
        slack_ticks_[k] = low ? slack_ticks_[k] + 1 : 0;
        if (slack_ticks_[k] == slack_after) faults_ |= msg::kFault_slack;
    }
    if (mode_ == msg::Mode::fault) {
        for (int k = 0; k < kInputs; ++k) last_.command_nm[k] = params_.home_nm[k];
        with_pipeline([&](auto& p) { p.reset(cal_, control_, params_.home_nm); });
    }
    // no home pose known: no pulses (boot); the rest of the tick (sensor checks, telemetry) runs all the same
    if (homed_)
        io_.write_servos(last_.command_nm);
    else
        io_.servos_off();
    update_servo_state();
    ++tick_;
    loop_cycles_ = io_.cycle_count() - start;
    if (params_.telemetry_divider && ++telemetry_count_ >= params_.telemetry_divider) {
        telemetry_count_ = 0;
        send_telemetry();
    }
}

void App::receive(uint8_t byte) {
    if (deframer_.push(byte)) handle_frame();
}

template <typename M>
void App::send(const M& m) {
    uint8_t payload[msg::kMaxPayload];
    uint8_t frame[kEncodedMax];
    const size_t len = m.encode(payload);
    io_.serial_write(frame, encode_frame(M::kId, tx_seq_++, payload, len, frame));
}

void App::ack(uint8_t type, uint8_t seq, msg::Status status) {
    msg::Ack a;
    a.acked_type = type;
    a.acked_seq = seq;
    a.status = uint8_t(status);
    last_reliable_type_ = type;
    last_reliable_seq_ = seq;
    last_status_ = uint8_t(status);
    send(a);
}

void App::send_hello() {
    msg::HelloReply r;
    r.protocol_version = msg::kProtocolVersion;
    r.schema_hash = msg::kSchemaHash;
    r.firmware_version = config_.firmware_version;
    r.cables = uint8_t(kInputs);
    for (int k = 0; k < 16; ++k) r.model_id[k] = info_.model_id[k];
    r.hidden = uint16_t(hidden_);
    r.control_rate_hz = config_.control_rate_hz;
    r.sample_rate_hz = config_.sample_rate_hz;
    r.mode = uint8_t(mode_);
    for (int s = 0; s < 2; ++s) r.weight_slots[s] = weight_slots_[s];
    r.servo = uint8_t(servo_);
    for (int f = 0; f < kRegionFaces; ++f) {  // the host warns before a compliant run starts outside it
        r.region_lo_nm[f] = info_.region.lo_nm[f];
        r.region_hi_nm[f] = info_.region.hi_nm[f];
    }
    r.adc_max = config_.adc_max;
    r.cycle_hz = config_.cycle_hz;
    r.gauges_set = params_.gauges_set;
    for (int k = 0; k < kInputs; ++k) {  // the calibration in force: a recording through the board carries it
        r.gauge_gain_q16[k] = params_.gain_q16[k];
        r.gauge_offset_q16[k] = params_.offset_q16[k];
        r.rail_low_counts[k] = params_.rail_low_counts[k];
        r.rail_high_counts[k] = params_.rail_high_counts[k];
    }
    send(r);
}

void App::send_telemetry() {
    msg::Telemetry t;
    t.tick = tick_;
    t.mode = uint8_t(mode_);
    t.faults = faults_;
    for (int k = 0; k < kInputs; ++k) {
        t.command_nm[k] = last_.command_nm[k];
        t.position_nm[k] = last_.command_nm[k];
        t.tension_mN[k] = last_.tension_mN[k];
        t.f_int_mN[k] = last_.f_int_mN[k];
        t.f_ext_mN[k] = last_.f_ext_mN[k];
    }
    t.loop_cycles = loop_cycles_;
    t.overruns = overruns_;
    t.bad_frames = uint16_t(bad_frames());
    t.queued = uint16_t(queued_);
    t.servo = uint8_t(servo_);
    int32_t filtered_q16[kInputs] = {};
    with_pipeline([&](auto& p) {
        for (int k = 0; k < kInputs; ++k) filtered_q16[k] = p.filtered_q16(k);
    });
    for (int k = 0; k < kInputs; ++k)  // Q16 to Q2, rounded; the 14-bit clamp of the raw samples keeps it in range
        t.gauge_q2[k] = uint16_t(clamp64(round_shift(filtered_q16[k], kFilterFrac - 2), 0, 0xFFFF));
    send(t);
}

msg::Status App::handle_set_params(const msg::SetParams& m) {
    constexpr uint8_t kMotion = uint8_t(msg::ParamGroup::motion), kGauges = uint8_t(msg::ParamGroup::gauges);
    const bool motion = m.groups & kMotion, gauges = m.groups & kGauges;
    if (m.groups == 0 || (m.groups & ~(kMotion | kGauges))) return msg::Status::bad_value;
    // a speed of 0 would leave the controller and idle's ramp unable to move
    // a deadline of 0 ticks would hold at once; the safe tension may be lowered, never raised past the ceiling;
    // a slack threshold at or above it would report every cable slack while over-tension releases it
    if (motion && (m.q_min_nm >= m.q_max_nm || m.max_step_nm <= 0 || m.beta_gain_q16 < 0 || m.max_tension_mN <= 0 ||
                   m.max_tension_mN > limits::kMaxTensionMn || m.deadline_ticks == 0 || m.slack_mN < 0 ||
                   m.slack_mN >= m.max_tension_mN || m.boot_mode > uint8_t(msg::Mode::hold) ||
                   m.boot_mode == uint8_t(msg::Mode::collect)))
        return msg::Status::bad_value;
    for (int k = 0; motion && k < kInputs; ++k)
        if (m.lambda_mN[k] < 0 || m.home_nm[k] < m.q_min_nm || m.home_nm[k] > m.q_max_nm) return msg::Status::bad_value;
    // the gauges: a gain of 0 or below would blind the over-tension check; the high rail cannot be switched off
    // (at most full scale), the low one can (0), for an amplifier whose zero is 0 V
    constexpr int32_t kOffsetLimit = kAdcMax << kFilterFrac;
    for (int k = 0; gauges && k < kInputs; ++k)
        if (m.gauge_gain_q16[k] <= 0 || m.gauge_offset_q16[k] < -kOffsetLimit || m.gauge_offset_q16[k] > kOffsetLimit ||
            m.rail_high_counts[k] > config_.adc_max || m.rail_low_counts[k] >= m.rail_high_counts[k])
            return msg::Status::bad_value;
    // a save erases a parameter sector (see flash_writable): refused whole, nothing applied
    if (m.save && !flash_writable(mode_)) return msg::Status::busy;
    if (motion) {
        for (int k = 0; k < kInputs; ++k) {
            params_.lambda_mN[k] = m.lambda_mN[k];
            params_.home_nm[k] = m.home_nm[k];
        }
        params_.beta_gain_q16 = m.beta_gain_q16;
        params_.max_step_nm = m.max_step_nm;
        params_.q_min_nm = m.q_min_nm;
        params_.q_max_nm = m.q_max_nm;
        params_.max_tension_mN = m.max_tension_mN;
        params_.deadline_ticks = m.deadline_ticks;
        params_.telemetry_divider = m.telemetry_divider;
        params_.boot_mode = m.boot_mode;
        params_.overrun_limit = m.overrun_limit;
        params_.slack_mN = m.slack_mN;
        params_.has_home = 1;
    }
    if (gauges) {
        for (int k = 0; k < kInputs; ++k) {
            params_.gain_q16[k] = m.gauge_gain_q16[k];
            params_.offset_q16[k] = m.gauge_offset_q16[k];
            params_.rail_low_counts[k] = m.rail_low_counts[k];
            params_.rail_high_counts[k] = m.rail_high_counts[k];
        }
        params_.gauges_set = 1;
        taring_ = false;  // these replace the offsets a tare still averaging would set
    }
    apply_params();
    if (motion && !homed_) {  // the first home pose since power-on: the pulses start at it (the servos were off)
        homed_ = true;
        reset_pipeline(params_.home_nm);
        update_servo_state();
    }
    if (m.save) {  // the groups set here replace theirs in the stored record; the others keep their stored values
        Params stored;
        if (!load_stored_params(&stored)) stored = default_params(config_.control_rate_hz, config_.adc_max);
        Params out = motion ? params_ : stored;
        const Params& from = gauges ? params_ : stored;
        for (int k = 0; k < kInputs; ++k) {
            out.gain_q16[k] = from.gain_q16[k];
            out.offset_q16[k] = from.offset_q16[k];
            out.rail_low_counts[k] = from.rail_low_counts[k];
            out.rail_high_counts[k] = from.rail_high_counts[k];
        }
        out.gauges_set = from.gauges_set;
        if (!storage_.save_params(reinterpret_cast<const uint8_t*>(&out), sizeof(out))) return msg::Status::storage;
    }
    return msg::Status::ok;
}

void App::handle_frame() {
    const uint8_t type = deframer_.type();
    const uint8_t seq = deframer_.seq();
    const uint8_t* payload = deframer_.payload();
    const size_t len = deframer_.payload_len();
    const bool repeat = type == last_reliable_type_ && seq == last_reliable_seq_;

#define TC_DECODE(M, var)                      \
    msg::M var;                                \
    if (!var.decode(payload, len)) {           \
        ++bad_payloads_;                       \
        if (msg::M::kReliable)                 \
            ack(type, seq, msg::Status::bad_value); \
        return;                                \
    }                                          \
    if (msg::M::kReliable && repeat) {         \
        ack(type, seq, msg::Status(last_status_)); \
        return;                                \
    }

    switch (type) {
        case msg::Hello::kId: {
            TC_DECODE(Hello, m)
            last_reliable_type_ = last_reliable_seq_ = -1;  // a new session: its sequence numbers start over
            send_hello();
            return;
        }
        case msg::SetMode::kId: {
            TC_DECODE(SetMode, m)
            msg::Status s = msg::Status::ok;
            if (m.mode > uint8_t(msg::Mode::hold))
                s = msg::Status::bad_value;
            else if (mode_ == msg::Mode::fault)
                s = msg::Status::bad_state;  // only clear_fault leaves a fault
            else if (m.mode == uint8_t(msg::Mode::compliant) && hidden_ == 0)
                s = msg::Status::bad_state;
            else if (!homed_ && m.mode != uint8_t(msg::Mode::idle))
                s = msg::Status::no_home;  // the servos are off: nothing to collect with, control or hold
            else if (m.mode == uint8_t(msg::Mode::compliant) && !params_.gauges_set)
                s = msg::Status::uncalibrated;  // F_ext from a nominal amplifier is no measurement of this robot
            else {
                faults_ &= uint16_t(~msg::kFault_deadline);
                enter(msg::Mode(m.mode));
            }
            ack(type, seq, s);
            return;
        }
        case msg::ClearFault::kId: {
            TC_DECODE(ClearFault, m)
            faults_ = 0;
            overruns_ = 0;  // the limit counts afresh
            if (mode_ == msg::Mode::fault) enter(msg::Mode::idle);
            for (int k = 0; k < kInputs; ++k) railed_low_[k] = railed_high_[k] = 0;
            for (int k = 0; k < kInputs; ++k) slack_ticks_[k] = 0;  // still slack: reported again in 50 ms
            ack(type, seq, msg::Status::ok);
            return;
        }
        case msg::SetParams::kId: {
            TC_DECODE(SetParams, m)
            ack(type, seq, handle_set_params(m));
            return;
        }
        case msg::Setpoints::kId: {
            TC_DECODE(Setpoints, m)
            constexpr int kTickBytes = 4 * kInputs;  // a tick's setpoints: one int32 per cable
            if (mode_ != msg::Mode::collect || m.q_nm_len % kTickBytes != 0) return;
            const int n = m.q_nm_len / kTickBytes;
            for (int t = 0; t < n && queued_ < kQueueTicks; ++t) {
                int32_t* slot = queue_[(queue_head_ + queued_) % kQueueTicks];
                for (int k = 0; k < kInputs; ++k) {
                    const uint8_t* b = m.q_nm + kTickBytes * t + 4 * k;
                    slot[k] = int32_t(uint32_t(b[0]) | (uint32_t(b[1]) << 8) | (uint32_t(b[2]) << 16) |
                                      (uint32_t(b[3]) << 24));
                }
                ++queued_;
            }
            since_command_ = 0;
            return;
        }
        case msg::Inject::kId: {
            TC_DECODE(Inject, m)
            constexpr int kTickBytes = 2 * kInputs;  // a tick's levels: one u16 per cable
            if (m.adc_q4_len % kTickBytes != 0) return;
            for (int t = 0; t < m.adc_q4_len / kTickBytes && injected_ < kQueueTicks; ++t) {
                uint16_t* slot = inject_[(inject_head_ + injected_) % kQueueTicks];
                for (int k = 0; k < kInputs; ++k)
                    slot[k] = uint16_t(m.adc_q4[kTickBytes * t + 2 * k] | (m.adc_q4[kTickBytes * t + 2 * k + 1] << 8));
                ++injected_;
            }
            return;
        }
        case msg::Tare::kId: {
            TC_DECODE(Tare, m)
            if (m.log2_samples > 16) {
                ack(type, seq, msg::Status::bad_value);
                return;
            }
            if (mode_ == msg::Mode::collect || mode_ == msg::Mode::compliant) {  // motion follows the gauges there
                ack(type, seq, msg::Status::bad_state);
                return;
            }
            tare_.begin(m.log2_samples);
            taring_ = true;
            ack(type, seq, msg::Status::ok);
            return;
        }
        // Everything that writes flash (upload_begin erases the inactive weight slot, chunks, commit and activate
        // program it, a parameter save erases a parameter sector) is refused with status busy outside idle and
        // fault: the CPU stalls for the erase, up to 2 s for a 128 KB sector, and byte programming 16 us a
        // byte, with no control tick and no safety check meanwhile (see flash_writable).
        case msg::UploadBegin::kId: {
            TC_DECODE(UploadBegin, m)
            if (!flash_writable(mode_)) {
                ack(type, seq, msg::Status::busy);
                return;
            }
            upload_crc_ = m.crc32;
            const bool ok = storage_.begin_weights(m.size);
            if (ok) weight_slots_[storage_.upload_slot()] = uint8_t(msg::Slot::empty);  // erased for the upload
            ack(type, seq, ok ? msg::Status::ok : msg::Status::bad_upload);
            return;
        }
        case msg::UploadChunk::kId: {
            TC_DECODE(UploadChunk, m)
            if (!flash_writable(mode_)) {
                ack(type, seq, msg::Status::busy);
                return;
            }
            ack(type, seq, storage_.write_weights(m.offset, m.data, m.data_len) ? msg::Status::ok : msg::Status::bad_upload);
            return;
        }
        case msg::UploadCommit::kId: {
            TC_DECODE(UploadCommit, m)
            if (!flash_writable(mode_)) {
                ack(type, seq, msg::Status::busy);
                return;
            }
            BlobInfo info;
            const bool whole = storage_.upload_size() > 0 && storage_.upload_written() == storage_.upload_size();
            const bool valid = whole && check_blob(storage_.pending_weights(), storage_.upload_size(), &info) == BlobStatus::ok;
            ack(type, seq, valid && storage_.commit_weights(upload_crc_) ? msg::Status::ok : msg::Status::bad_upload);
            return;
        }
        case msg::UploadActivate::kId: {
            TC_DECODE(UploadActivate, m)
            if (!flash_writable(mode_)) {  // a flash write; and never swap the model under the controller
                ack(type, seq, msg::Status::busy);
                return;
            }
            size_t n = 0;
            if (!storage_.activate_weights()) {
                ack(type, seq, msg::Status::bad_upload);
                return;
            }
            int slot = -1;
            const uint8_t* blob = storage_.active_weights(&n, &slot);
            const bool ok = bind_weights(blob, n);
            if (slot >= 0) {  // the slot report, without a scan: the new slot runs, the one that ran is the older
                if (ok && weight_slots_[1 - slot] == uint8_t(msg::Slot::running))
                    weight_slots_[1 - slot] = uint8_t(msg::Slot::valid);
                weight_slots_[slot] = uint8_t(ok ? msg::Slot::running : msg::Slot::rejected);
            }
            apply_params();
            int32_t commanded[kInputs];  // from the pose commanded last: the servos do not move
            for (int k = 0; k < kInputs; ++k) commanded[k] = last_.command_nm[k];
            reset_pipeline(commanded);
            if (ok) faults_ &= uint16_t(~msg::kFault_weights);
            ack(type, seq, ok ? msg::Status::ok : msg::Status::storage);
            return;
        }
        default:
            ++bad_payloads_;
            ack(type, seq, msg::Status::unknown);
    }
#undef TC_DECODE
}

}  // namespace tc
