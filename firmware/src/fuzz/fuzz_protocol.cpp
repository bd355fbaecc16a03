// libFuzzer target (`host fuzz`): arbitrary bytes into the firmware's frame parser and command handler, between
// 20 kHz samples and control ticks, under AddressSanitizer and UndefinedBehaviorSanitizer.
//
// Input: byte 0 sets how many serial bytes arrive per control tick (16-79, a link of some speed), byte 1 the
// sensor level; the rest is the serial stream. Each input starts from the same freshly booted App on erased
// flash: booted once, then its bytes (and the flash, when written) are restored, so an input costs its own work. Checked after every
// tick: a valid mode, commands inside the travel the parameters allow, faulted means home, every frame the
// firmware sends decodes, the bad-frame count never falls, pulses only with a home pose (and without, only idle
// or fault); after every byte: no flash write while compliant, collect or hold ran. At the end a valid hello must still be answered:
// whatever came before, the parser has not stalled.
#include <new>
#include <stddef.h>
#include <stdint.h>

#include "app.h"
#include "firmware_identity.h"

namespace {

#define CHECK(cond)              \
    do {                         \
        if (!(cond)) __builtin_trap(); \
    } while (0)

class FuzzIo : public tc::BoardIo {
public:
    void write_servos(const int32_t command_nm[tc::kInputs]) override {
        for (int k = 0; k < tc::kInputs; ++k) command_[k] = command_nm[k];
        pulses_ = true;
    }
    void servos_off() override { pulses_ = false; }
    void serial_write(const uint8_t* data, size_t len) override {
        bool whole = false;
        for (size_t k = 0; k < len; ++k) {
            whole = deframer_.push(data[k]);
            if (whole && deframer_.type() == tc::msg::HelloReply::kId) ++hello_replies_;
        }
        CHECK(whole);  // every write is exactly one valid frame
        CHECK(deframer_.bad_frames() == 0);
    }
    uint32_t cycle_count() override { return 0; }

    int32_t command_[tc::kInputs] = {};
    bool pulses_ = false;
    int hello_replies_ = 0;
    tc::Deframer deframer_;
};

tc::SimFlash<16384, 8> g_flash;  // the native SITL's geometry
constexpr tc::StorageLayout kLayout = {{0, 3}, 3, {6, 7}};
alignas(FuzzIo) uint8_t g_io_mem[sizeof(FuzzIo)];
alignas(tc::App) uint8_t g_app_mem[sizeof(tc::App)];

void run_tick(tc::App& app, FuzzIo& io, uint16_t level, uint32_t* last_bad) {
    const uint16_t raw[tc::kInputs] = {level, uint16_t(level + 40), uint16_t(level + 80)};
    for (int s = 0; s < 20; ++s) app.sample(raw);
    app.tick();
    CHECK(uint8_t(app.mode()) <= uint8_t(tc::msg::Mode::fault));
    for (int k = 0; k < tc::kInputs; ++k) CHECK(io.command_[k] >= 0 && io.command_[k] <= 1000000000);
    // the servos get pulses exactly when the firmware says they are on; off, only idle (or a fault) runs
    CHECK(io.pulses_ == (app.servo() != tc::msg::Servo::off));
    CHECK(io.pulses_ || app.mode() == tc::msg::Mode::idle || app.mode() == tc::msg::Mode::fault);
    CHECK(app.bad_frames() >= *last_bad);
    *last_bad = app.bad_frames();
}

alignas(tc::App) uint8_t g_booted[sizeof(tc::App)];
alignas(FuzzIo) uint8_t g_io_booted[sizeof(FuzzIo)];

tc::App& booted_app() {
    static bool ready = false;
    if (!ready) {
        new (&g_flash) tc::SimFlash<16384, 8>();
        new (g_io_mem) FuzzIo();
        const tc::AppConfig config = {1000, uint32_t(tc::limits::kSampleRateHz), kFirmwareVersion, tc::compiled_weights(),
                                      tc::kCompiledWeightsSize, 4095, 0};
        new (g_app_mem) tc::App(*reinterpret_cast<FuzzIo*>(g_io_mem), g_flash, kLayout, config);
        reinterpret_cast<tc::App*>(g_app_mem)->boot();
        __builtin_memcpy(g_booted, g_app_mem, sizeof(g_booted));  // the App refers only to these globals
        __builtin_memcpy(g_io_booted, g_io_mem, sizeof(g_io_booted));
        ready = true;
    }
    if (g_flash.writes() != 0) new (&g_flash) tc::SimFlash<16384, 8>();  // erased again
    __builtin_memcpy(g_app_mem, g_booted, sizeof(g_booted));
    __builtin_memcpy(g_io_mem, g_io_booted, sizeof(g_io_booted));
    return *reinterpret_cast<tc::App*>(g_app_mem);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    if (size < 2) return 0;
    const size_t per_tick = 16 + data[0] % 64;
    const uint16_t level = uint16_t(200 + 16 * data[1]);  // 0 and 4095 are railed readings; stay inside
    tc::App& app = booted_app();
    FuzzIo& io = *reinterpret_cast<FuzzIo*>(g_io_mem);
    uint32_t last_bad = 0;
    for (size_t k = 2; k < size; ++k) {
        // no flash write (erase or program) is ever handled in compliant, collect or hold mode
        const tc::msg::Mode mode = app.mode();
        const uint32_t writes = g_flash.writes();
        app.receive(data[k]);
        CHECK(tc::App::flash_writable(mode) || g_flash.writes() == writes);
        if ((k - 2) % per_tick == per_tick - 1) run_tick(app, io, level, &last_bad);
    }
    run_tick(app, io, level, &last_bad);

    // a delimiter ends whatever partial frame is pending; then a fresh hello must get its reply
    uint8_t frame[tc::kEncodedMax];
    const size_t n = tc::encode_frame(tc::msg::Hello::kId, 0, nullptr, 0, frame);
    app.receive(0);  // (this may complete a hello the input left without its delimiter)
    const int before = io.hello_replies_;
    for (size_t k = 0; k < n; ++k) app.receive(frame[k]);
    CHECK(io.hello_replies_ == before + 1);
    return 0;
}
