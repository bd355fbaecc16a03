// `program powercut BLOB_A BLOB_B [--torn]`: a power cut at every write step of a weight upload, on the
// simulated flash. For n = 0, 1, 2, ...: a fresh board gets model A by a complete upload, then receives the
// frames of an upload of B with the power failing after n flash writes (--torn: the n-th write itself is cut
// halfway); then it boots again with power restored. One line per n:
// "n <writes done> <model id booted> <hidden> <slot 0> <slot 1>" (the boot's msg::Slot report).
// The sequence ends at the first n the upload completes. The host (tests/test_reliability.py) checks every
// boot ran a valid model: A before the activation word is written, B after, and named the cut-short slot.
//
// `program slots BLOB_A BLOB_B`: a board with A uploaded gets B written into its other slot through the storage
// alone (no model check, as a firmware with another blob format would have left it), boots ("stored"); then one
// byte of B's data flips and it boots again ("flipped"). One line each: "<case> <model id> <hidden> <s0> <s1>".
//
// `program powercut-params [--torn]`: a power cut at every flash write of a parameter save. For n = 0, 1, ...: a
// fresh board stores record A (set_params of both groups, save), then gets a gauge calibration B alone (set_params
// of the gauge group, save: A's motion settings with B's gauges) with the power failing after n flash writes, and
// boots again with power restored. One line per n: "n <writes done> <gain_q16 of cable 1> <home_nm of cable 1>
// <has_home> <rail_low of cable 1>" of the parameters it booted with; it ends at the first n the save completes.
#include <new>
#include <stdio.h>
#include <string.h>

#include "app.h"
#include "firmware_identity.h"
#include "powercut.h"

namespace {

class QuietIo : public tc::BoardIo {
public:
    void write_servos(const int32_t*) override {}
    void servos_off() override {}
    void serial_write(const uint8_t*, size_t) override {}
    uint32_t cycle_count() override { return 0; }
};

using BoardFlash = tc::SimFlash<16384, 8>;
BoardFlash g_flash;
constexpr tc::StorageLayout kLayout = {{0, 3}, 3, {6, 7}};
QuietIo g_io;
alignas(tc::App) uint8_t g_app_mem[sizeof(tc::App)];
constexpr size_t kMaxBlob = 1 << 17;
uint8_t g_a[kMaxBlob], g_b[kMaxBlob];

tc::App& boot() {
    const tc::AppConfig config = {100, uint32_t(tc::limits::kSampleRateHz), kFirmwareVersion, tc::compiled_weights(),
                                  tc::kCompiledWeightsSize, 4095, 0};
    tc::App& app = *new (g_app_mem) tc::App(g_io, g_flash, kLayout, config);
    app.boot();
    return app;
}

template <typename M>
void send(tc::App& app, const M& m, uint8_t seq) {
    uint8_t payload[tc::msg::kMaxPayload], frame[tc::kEncodedMax];
    const size_t n = tc::encode_frame(M::kId, seq, payload, m.encode(payload), frame);
    for (size_t k = 0; k < n; ++k) app.receive(frame[k]);
}

void upload(tc::App& app, const uint8_t* blob, size_t len) {
    uint8_t seq = 0;
    tc::msg::UploadBegin begin;
    begin.size = uint32_t(len);
    begin.crc32 = tc::crc32(blob, len);
    send(app, begin, seq++);
    for (size_t off = 0; off < len; off += sizeof(tc::msg::UploadChunk::data)) {
        tc::msg::UploadChunk chunk;
        chunk.offset = uint32_t(off);
        chunk.data_len = uint8_t(len - off < sizeof(chunk.data) ? len - off : sizeof(chunk.data));
        memcpy(chunk.data, blob + off, chunk.data_len);
        send(app, chunk, seq++);
    }
    send(app, tc::msg::UploadCommit(), seq++);
    send(app, tc::msg::UploadActivate(), seq++);
}

void print_boot(tc::App& app) {
    for (int k = 0; k < 16; ++k) printf("%02x", app.model_id()[k]);
    printf(" %d %u %u\n", app.hidden(), unsigned(app.weight_slots()[0]), unsigned(app.weight_slots()[1]));
}

size_t load(const char* path, uint8_t* out) {
    FILE* f = fopen(path, "rb");
    if (!f) return 0;
    const size_t n = fread(out, 1, kMaxBlob, f);
    fclose(f);
    return n;
}

// BLOB_A and BLOB_B of `program <command> BLOB_A BLOB_B ...` into g_a and g_b; false (after one line) on failure
bool load_both(int argc, char** argv, const char* usage, size_t* len_a, size_t* len_b) {
    if (argc < 4) {
        fprintf(stderr, "error: %s\n", usage);
        return false;
    }
    *len_a = load(argv[2], g_a);
    *len_b = load(argv[3], g_b);
    if (!*len_a || !*len_b) {
        fprintf(stderr, "error: cannot read the two weight blobs\n");
        return false;
    }
    return true;
}

}  // namespace

int run_powercut(int argc, char** argv) {
    size_t len_a, len_b;
    if (!load_both(argc, argv, "powercut needs BLOB_A BLOB_B [--torn]", &len_a, &len_b)) return 2;
    const bool torn = argc > 4 && strcmp(argv[4], "--torn") == 0;
    for (uint32_t n = torn ? 1 : 0;; ++n) {
        new (&g_flash) BoardFlash();
        upload(boot(), g_a, len_a);
        const uint32_t before = g_flash.writes();
        g_flash.cut_power_after(n, torn);
        upload(boot(), g_b, len_b);
        const uint32_t done = g_flash.writes() - before;
        g_flash.restore_power();
        tc::App& app = boot();
        printf("%u %u ", unsigned(n), unsigned(done));
        print_boot(app);
        if (done < n || (torn && done <= n - 1)) break;  // the upload needed fewer writes: it completed
        if (n > 100000) return 2;
    }
    return 0;
}

namespace {

tc::msg::SetParams params_record(bool motion, int32_t gain_q16, int32_t home_nm, uint16_t rail_low) {
    tc::msg::SetParams m;
    const tc::Params d = tc::default_params(100, 4095);
    m.groups = uint8_t((motion ? uint8_t(tc::msg::ParamGroup::motion) : 0) | uint8_t(tc::msg::ParamGroup::gauges));
    m.beta_gain_q16 = d.beta_gain_q16;
    m.max_step_nm = d.max_step_nm;
    m.q_min_nm = d.q_min_nm;
    m.q_max_nm = d.q_max_nm;
    m.max_tension_mN = d.max_tension_mN;
    m.deadline_ticks = d.deadline_ticks;
    m.telemetry_divider = d.telemetry_divider;
    m.overrun_limit = d.overrun_limit;
    m.slack_mN = d.slack_mN;
    m.save = 1;
    for (int k = 0; k < tc::kInputs; ++k) {
        m.home_nm[k] = home_nm;
        m.gauge_gain_q16[k] = gain_q16;
        m.gauge_offset_q16[k] = d.offset_q16[k];
        m.rail_low_counts[k] = rail_low;
        m.rail_high_counts[k] = d.rail_high_counts[k];
    }
    return m;
}

}  // namespace

int run_powercut_params(int argc, char** argv) {
    const bool torn = argc > 2 && strcmp(argv[2], "--torn") == 0;
    for (uint32_t n = torn ? 1 : 0;; ++n) {
        new (&g_flash) BoardFlash();
        send(boot(), params_record(true, 20 << 16, 20000000, 50), 0);
        const uint32_t before = g_flash.writes();
        g_flash.cut_power_after(n, torn);
        send(boot(), params_record(false, 25 << 16, 0, 90), 0);
        const uint32_t done = g_flash.writes() - before;
        g_flash.restore_power();
        const tc::Params& p = boot().params();
        printf("%u %u %d %d %u %u\n", unsigned(n), unsigned(done), int(p.gain_q16[0]), int(p.home_nm[0]),
               unsigned(p.has_home), unsigned(p.rail_low_counts[0]));
        if (done < n || (torn && done <= n - 1)) break;  // the save needed fewer writes: it completed
        if (n > 1000) return 2;
    }
    return 0;
}

int run_slots(int argc, char** argv) {
    size_t len_a, len_b;
    if (!load_both(argc, argv, "slots needs BLOB_A BLOB_B", &len_a, &len_b)) return 2;
    new (&g_flash) BoardFlash();
    upload(boot(), g_a, len_a);
    tc::Storage storage(g_flash, kLayout);
    if (!storage.begin_weights(uint32_t(len_b)) || !storage.write_weights(0, g_b, len_b) ||
        !storage.commit_weights(tc::crc32(g_b, len_b)) || !storage.activate_weights()) {
        fprintf(stderr, "error: the storage did not take blob B\n");
        return 2;
    }
    printf("stored ");
    print_boot(boot());
    // B is in the slot the upload of A did not use: slot 1 on a fresh board
    const size_t data = g_flash.sector_offset(kLayout.weight_slot[1]) + tc::Storage::kHeader;
    g_flash.raw()[data + len_b / 2] ^= 0x10;
    printf("flipped ");
    print_boot(boot());
    return 0;
}
