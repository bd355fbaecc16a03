// Native (host-PC) build of the firmware core: check weight blobs and replay recorded ticks through the pipeline.
//
//   program info                       compiled-in default weights
//   program check BLOB                 validate a weight blob file
//   program replay BLOB|default IN OUT run a replay file (host/replay.py) through the core, write its outputs
//   program sitl --serial-fd FD [--rate HZ] [--flash FILE]   software-in-the-loop (sitl.cpp)
//   program powercut BLOB_A BLOB_B [--torn]   a power cut at every flash write of an upload (powercut.cpp)
//   program slots BLOB_A BLOB_B         the boot's weight-slot report for a refused and a damaged slot
//   program powercut-params [--torn]    a power cut at every flash write of a parameter save (powercut.cpp)
//   program tables IN OUT               the LSTM's table lookups: every int16 gate input, IN's cell inputs
//
// Errors are one line on stderr and a non-zero exit. This file may use the C library's file I/O and a heap-free
// static buffer; the core itself (firmware/lib/core) uses neither.
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "firmware_identity.h"
#include "generated/replay_format.h"
#include "pipeline.h"
#include "powercut.h"
#include "sitl.h"
#include "weights.h"

namespace {

constexpr size_t kMaxBlob = 1 << 17;
alignas(8) uint8_t g_blob[kMaxBlob];

int fail(const char* what, const char* detail = nullptr) {
    if (detail)
        fprintf(stderr, "error: %s: %s\n", what, detail);
    else
        fprintf(stderr, "error: %s\n", what);
    return 2;
}

void print_id(const uint8_t id[16]) {
    for (int k = 0; k < 16; ++k) printf("%02x", id[k]);
}

// Loads BLOB (a file, or "default" for the compiled-in weights) and checks it; returns its bytes or null.
const uint8_t* load_blob(const char* path, tc::BlobInfo* info) {
    const uint8_t* data;
    size_t len;
    if (strcmp(path, "default") == 0) {
        if (!tc::kDefaultWeightsFit) {
            fprintf(stderr, "error: no compiled-in weights: the default weights drive %d cables, this build %d; "
                    "upload a model of %d, or build with TC_DEFAULT_WEIGHTS_HEADER naming one\n",
                    tc::kDefaultWeightsCables, int(tc::kInputs), int(tc::kInputs));
            return nullptr;
        }
        data = tc::compiled_weights();
        len = tc::kCompiledWeightsSize;
    } else {
        FILE* f = fopen(path, "rb");
        if (!f) {
            fail("cannot open weight blob", path);
            return nullptr;
        }
        len = fread(g_blob, 1, kMaxBlob, f);
        const bool more = fgetc(f) != EOF;
        fclose(f);
        if (more) {
            fail("weight blob larger than any supported model", path);
            return nullptr;
        }
        data = g_blob;
    }
    const tc::BlobStatus status = tc::check_blob(data, len, info);
    if (status != tc::BlobStatus::ok) {
        if (status == tc::BlobStatus::bad_crc)
            fprintf(stderr, "error: %s (stored %08x, computed %08x)\n", tc::blob_status_text(status),
                    unsigned(info->stored_crc32), unsigned(info->crc32));
        else if (status == tc::BlobStatus::bad_version)
            fprintf(stderr, "error: weight blob format version %u, this build reads version %u; re-export it with "
                    "host export-weights\n", unsigned(tc::read_u16(data + tc::kHeader_format_version)),
                    unsigned(tc::kBlobFormatVersion));
        else if (status == tc::BlobStatus::wrong_cables)
            fprintf(stderr, "error: the weights drive %u cables, this build %d: build it with -DTC_CABLES=%u, or export "
                    "a model of %d\n", unsigned(tc::read_u16(data + tc::kHeader_inputs)), int(tc::kInputs),
                    unsigned(tc::read_u16(data + tc::kHeader_inputs)), int(tc::kInputs));
        else
            fail(tc::blob_status_text(status));
        return nullptr;
    }
    return data;
}

template <int H>
int replay(const uint8_t* blob, const tc::BlobInfo& info, FILE* in, FILE* out) {
    int32_t hdr[tc::kReplayHeaderWords];
    if (fread(hdr, sizeof(int32_t), tc::kReplayHeaderWords, in) != size_t(tc::kReplayHeaderWords))
        return fail("replay input too short for its header");
    if (hdr[tc::kReplay_magic] != tc::kReplayMagic || hdr[tc::kReplay_version] != tc::kReplayVersion)
        return fail("not a replay file of this version");
    const int32_t ticks = hdr[tc::kReplay_ticks];
    const int32_t per_tick = hdr[tc::kReplay_samples_per_tick];
    if (ticks < 1 || per_tick < 1 || per_tick > 1000) return fail("replay header has bad tick counts");
    if (hdr[tc::kReplay_cables] != tc::kInputs) return fail("the replay is of another cable count than this build's");
    int32_t per_cable[tc::kReplayPerCableFields][tc::kInputs];
    if (fread(per_cable, sizeof(per_cable), 1, in) != 1) return fail("replay input too short for its header");

    tc::Calibration cal;
    tc::DeadbandParams control;
    for (int k = 0; k < tc::kInputs; ++k) {
        cal.gain_q16[k] = per_cable[tc::kReplayPerCable_gain_q16][k];
        cal.offset_q16[k] = per_cable[tc::kReplayPerCable_offset_q16][k];
        control.lambda_mN[k] = per_cable[tc::kReplayPerCable_lambda_mN][k];
    }
    control.gain_q16 = hdr[tc::kReplay_control_gain_q16];
    control.max_step_nm = hdr[tc::kReplay_max_step_nm];
    control.q_min_nm = hdr[tc::kReplay_q_min_nm];
    control.q_max_nm = hdr[tc::kReplay_q_max_nm];

    const int32_t model_divider = hdr[tc::kReplay_model_divider];
    if (model_divider < 1) return fail("replay header has a bad model divider");
    const int32_t tare_log2 = hdr[tc::kReplay_tare_log2];
    if (tare_log2 > 16) return fail("replay tare too long");
    if (tare_log2 >= 0) {
        tc::Tare tare;
        tare.begin(tare_log2);
        uint16_t raw[tc::kInputs];
        while (!tare.done()) {
            if (fread(raw, sizeof(uint16_t), tc::kInputs, in) != size_t(tc::kInputs))
                return fail("replay input ends inside the tare samples");
            tare.add(raw);
        }
        for (int k = 0; k < tc::kInputs; ++k) cal.offset_q16[k] = tare.offset_q16(k);
    }

    static tc::CompliancePipeline<H> pipeline;
    pipeline.bind(blob, info);
    static uint16_t raw[1000][tc::kInputs];
    for (int32_t t = 0; t < ticks; ++t) {
        int32_t setpoint[tc::kInputs];
        int32_t mode;
        if (fread(setpoint, sizeof(int32_t), tc::kInputs, in) != size_t(tc::kInputs) ||
            fread(&mode, sizeof(int32_t), 1, in) != 1 ||
            fread(raw, sizeof(uint16_t), size_t(tc::kInputs) * per_tick, in) != size_t(tc::kInputs) * per_tick)
            return fail("replay input ends before its last tick");
        if (t == 0) pipeline.reset(cal, control, setpoint);
        for (int32_t s = 0; s < per_tick; ++s) pipeline.sample(raw[s]);
        tc::TickOutput o;
        pipeline.tick(setpoint, mode != 0, &o, t % model_divider == 0);
        if (fwrite(&o, sizeof(o), 1, out) != 1) return fail("cannot write the replay output");
    }
    return 0;
}

int cmd_replay(const char* blob_path, const char* in_path, const char* out_path) {
    tc::BlobInfo info;
    const uint8_t* blob = load_blob(blob_path, &info);
    if (!blob) return 2;
    FILE* in = fopen(in_path, "rb");
    if (!in) return fail("cannot open replay input", in_path);
    FILE* out = fopen(out_path, "wb");
    if (!out) {
        fclose(in);
        return fail("cannot create replay output", out_path);
    }
    int rc;
    switch (info.hidden) {
        case 32: rc = replay<32>(blob, info, in, out); break;
        case 64: rc = replay<64>(blob, info, in, out); break;
        default: rc = fail(tc::blob_status_text(tc::BlobStatus::unsupported_shape));
    }
    fclose(in);
    if (fclose(out) != 0 && rc == 0) rc = fail("cannot write the replay output");
    return rc;
}

// OUT (int32 each): sigmoid_gate and tanh_gate of every int16 z from -32768 up, then tanh_cell of every int32 in
// IN at each cell_frac from kCellFracMin to kCellFracMax
int cmd_tables(const char* in_path, const char* out_path) {
    FILE* in = fopen(in_path, "rb");
    if (!in) return fail("cannot open table input", in_path);
    FILE* out = fopen(out_path, "wb");
    if (!out) {
        fclose(in);
        return fail("cannot create table output", out_path);
    }
    static int32_t cells[1 << 16];
    const size_t n = fread(cells, sizeof(int32_t), sizeof(cells) / sizeof(int32_t), in);
    fclose(in);
    bool ok = true;
    auto put = [&](int32_t v) { ok = ok && fwrite(&v, sizeof(v), 1, out) == 1; };
    for (int32_t z = INT16_MIN; z <= INT16_MAX; ++z) put(tc::sigmoid_gate(z));
    for (int32_t z = INT16_MIN; z <= INT16_MAX; ++z) put(tc::tanh_gate(z));
    for (int frac = tc::kCellFracMin; frac <= tc::kCellFracMax; ++frac)
        for (size_t k = 0; k < n; ++k) put(tc::tanh_cell(cells[k], frac));
    if (fclose(out) != 0 || !ok) return fail("cannot write the table output", out_path);
    return 0;
}

int cmd_check(const char* path) {
    tc::BlobInfo info;
    if (!load_blob(path, &info)) return 2;
    printf("ok: LSTM-%d, %u bytes, crc32 %08x, model ", info.hidden, unsigned(info.size), unsigned(info.crc32));
    print_id(info.model_id);
    printf(", cables %d, deadband", int(tc::kInputs));
    for (int k = 0; k < tc::kInputs; ++k) printf(" %d", int(info.lambda_mN[k]));
    printf(" mN");
    bool bounded = false;
    for (int f = 0; f < tc::kRegionFaces; ++f)
        bounded = bounded || info.region.lo_nm[f] != INT32_MIN || info.region.hi_nm[f] != INT32_MAX;
    printf(bounded ? ", region of %d faces\n" : ", no region (unbounded)\n", tc::kRegionFaces);
    return 0;
}

}  // namespace

int main(int argc, char** argv) {
    if (argc == 2 && strcmp(argv[1], "info") == 0) return cmd_check("default");
    if (argc == 3 && strcmp(argv[1], "check") == 0) return cmd_check(argv[2]);
    if (argc == 5 && strcmp(argv[1], "replay") == 0) return cmd_replay(argv[2], argv[3], argv[4]);
    if (argc >= 2 && strcmp(argv[1], "sitl") == 0) return run_sitl(argc, argv);
    if (argc >= 2 && strcmp(argv[1], "powercut") == 0) return run_powercut(argc, argv);
    if (argc >= 2 && strcmp(argv[1], "slots") == 0) return run_slots(argc, argv);
    if (argc >= 2 && strcmp(argv[1], "powercut-params") == 0) return run_powercut_params(argc, argv);
    if (argc == 4 && strcmp(argv[1], "tables") == 0) return cmd_tables(argv[2], argv[3]);
    fprintf(stderr,
            "usage: %s info | check BLOB | replay BLOB|default IN OUT | tables IN OUT | sitl ... | powercut | slots\n",
            argv[0]);
    return 2;
}
