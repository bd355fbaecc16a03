// The STM32F4 image: a standalone compliance controller (boards), or the same application lock-stepped with the
// host's simulator over a second serial port (TC_BOARD_QEMU, hardware in the loop under qemu-system-arm).
//
// Boards: TIM2 triggers the 3 gauge conversions at 20 kHz; the ADC interrupt (highest priority) only stores the
// samples in one half of a double buffer. Every 20 samples (1 kHz) it pends PendSV (lowest priority), which feeds
// them to the application's 20 kHz filter, hands it the received protocol bytes, runs the control tick, writes
// the servos and refreshes the watchdog. A tick still running when the next is due is an overrun: counted, and the
// late samples replace the buffer. All application state is touched from PendSV only.
#include <new>
#include <stdint.h>

#include "app.h"
#include "board.h"
#include "firmware_identity.h"

namespace {

constexpr int kPerTick = int(board::kSampleRateHz / board::kControlRateHz);
static_assert(board::kSampleRateHz % board::kControlRateHz == 0, "the control rate must divide the sample rate");

board::SerialPort g_serial;
board::InternalFlash g_flash;

class Stm32Io : public tc::BoardIo {
public:
    void write_servos(const int32_t command_nm[tc::kInputs]) override {
        for (int k = 0; k < tc::kInputs; ++k) {
            command_[k] = command_nm[k];
#ifndef TC_BOARD_QEMU
            board::set_servo_nm(k, command_nm[k]);
#endif
        }
    }
    void servos_off() override {
        for (int k = 0; k < tc::kInputs; ++k) {
            command_[k] = INT32_MIN;  // the QEMU image's reply: no pulse (as the native SITL's)
#ifndef TC_BOARD_QEMU
            board::servo_off(k);
#endif
        }
    }
    void serial_write(const uint8_t* data, size_t len) override { g_serial.write(data, len); }
    uint32_t cycle_count() override { return board::cycles(); }
    int32_t command_[tc::kInputs] = {};
};
Stm32Io g_io;

alignas(tc::App) uint8_t g_app_storage[sizeof(tc::App)];
tc::App* g_app = nullptr;

tc::App& make_app(uint16_t control_rate_hz) {
    const tc::AppConfig config = {control_rate_hz, board::kSampleRateHz, kFirmwareVersion, tc::compiled_weights(),
                                  tc::kCompiledWeightsSize, 4095, board::kSysclkHz};
    g_app = new (g_app_storage) tc::App(g_io, g_flash, board::kStorageLayout, config);
    g_app->boot();
    return *g_app;
}

[[maybe_unused]] void feed_serial(tc::App& app) {
    uint8_t b;
    while (g_serial.pop(&b)) app.receive(b);
}

}  // namespace

extern "C" void USART1_IRQHandler() { g_serial.on_interrupt(); }
extern "C" void USART2_IRQHandler() { g_serial.on_interrupt(); }
extern "C" void USART3_IRQHandler() { g_serial.on_interrupt(); }

#ifndef TC_BOARD_QEMU

namespace {
uint16_t g_samples[2][kPerTick][tc::kInputs];
volatile int g_fill_half = 0, g_fill_count = 0, g_ready_half = 0;
volatile bool g_tick_pending = false;
volatile uint32_t g_overruns = 0;
}  // namespace

extern "C" void ADC_IRQHandler() {
    board::read_samples(g_samples[g_fill_half][g_fill_count]);
    if (++g_fill_count < kPerTick) return;
    g_fill_count = 0;
    if (g_tick_pending) {
        ++g_overruns;  // the last tick has not finished: its successor's samples overwrite this half
        return;
    }
    g_ready_half = g_fill_half;
    g_fill_half ^= 1;
    g_tick_pending = true;
    reg::at(reg::kScbIcsr) = reg::kIcsrPendSvSet;
}

extern "C" void PendSV_Handler() {
    tc::App& app = *g_app;
    for (int s = 0; s < kPerTick; ++s) app.sample(g_samples[g_ready_half][s]);
    feed_serial(app);
    for (uint32_t n = g_overruns; n > 0; --n) app.overrun();
    g_overruns = 0;
    app.tick();
    board::watchdog_refresh();
    g_tick_pending = false;
}

int main() {
    board::init_clocks();
    board::init_pins();
    board::init_cycle_counter();
    board::watchdog_start(board::kWatchdogEraseMs);  // booting reads and may erase flash
    board::init_servos();
    g_serial.init(board::kConfig.usart, board::kConfig.usart_irq, board::kConfig.usart_on_apb2);
    make_app(board::kControlRateHz);
    board::watchdog_set_timeout(board::kWatchdogMs);
    reg::at(reg::kScbShpr3) |= 0xFFu << 16;  // PendSV lowest
    board::start_sampling();
    for (;;) asm volatile("wfi");
}

#else  // TC_BOARD_QEMU: hardware in the loop

namespace {
// The simulator's side of the image: the same records as the native SITL's stdin/stdout (host/sitl.py), after a
// start record "HIL1" + control rate (u32), through two host FIFOs opened by ARM semihosting. A serial port
// would do too, but QEMU hands a UART one byte per main-loop turn: 1200 bytes a tick ran at 0.3 s per tick.
int semihost(int op, const void* args) {
    register int r0 asm("r0") = op;
    register const void* r1 asm("r1") = args;
    asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}
constexpr int kSysOpen = 0x01, kSysWrite = 0x05, kSysRead = 0x06, kSysExit = 0x18;
int hil_in = -1, hil_out = -1;

int hil_open(const char* name, int len, int mode) {  // mode 1: "rb", 5: "wb"
    const uint32_t args[3] = {uint32_t(reinterpret_cast<uintptr_t>(name)), uint32_t(mode), uint32_t(len)};
    return semihost(kSysOpen, args);
}
bool hil_read(void* buf, uint32_t len) {
    uint8_t* p = static_cast<uint8_t*>(buf);
    while (len > 0) {
        const uint32_t args[3] = {uint32_t(hil_in), uint32_t(reinterpret_cast<uintptr_t>(p)), len};
        const uint32_t left = uint32_t(semihost(kSysRead, args));  // bytes not read
        if (left >= len) return false;  // end of file: the simulator has gone
        p += len - left;
        len = left;
    }
    return true;
}
void hil_write(const void* buf, uint32_t len) {
    const uint32_t args[3] = {uint32_t(hil_out), uint32_t(reinterpret_cast<uintptr_t>(buf)), len};
    semihost(kSysWrite, args);
}

constexpr int kRawChunk = 100;  // samples read per semihosting call: a 20 Hz tick's 1000 take ten
uint16_t g_raw[kRawChunk][tc::kInputs];
uint32_t g_rx_total = 0;

// one received protocol byte into the application, counted for pacing; false when none is waiting
bool receive_one(tc::App& app) {
    uint8_t b;
    if (!g_serial.pop(&b)) return false;
    ++g_rx_total;
    app.receive(b);
    return true;
}
}  // namespace

int main() {
    board::init_clocks();
    g_serial.init(board::kConfig.usart, board::kConfig.usart_irq, board::kConfig.usart_on_apb2);
    hil_in = hil_open("hil.in", 6, 1);
    hil_out = hil_open("hil.out", 7, 5);
    uint32_t start[2];
    if (hil_in < 0 || hil_out < 0 || !hil_read(start, sizeof(start)) || start[0] != 0x314C4948u)  // "HIL1"
        for (;;) {
        }
    const uint32_t rate = start[1];
    const int per_tick = rate >= 20 && rate <= board::kSampleRateHz && board::kSampleRateHz % rate == 0
                             ? int(board::kSampleRateHz / rate) : kPerTick;
    tc::App& app = make_app(uint16_t(board::kSampleRateHz / per_tick));
    const uint32_t cables = uint32_t(tc::kInputs);  // first record, as the native SITL's: the host checks the count
    hil_write(&cables, sizeof(cables));
    for (;;) {
        uint32_t head[2];  // as the native SITL's: expected protocol bytes, flags (bit 0: this tick overran)
        if (!hil_read(head, sizeof(head))) break;  // the simulator has gone
        const uint32_t expected = head[0];
        if (head[1] & 1u) app.overrun();
        bool complete = true;
        for (int first = 0; first < per_tick && complete; first += kRawChunk) {
            const int n = per_tick - first < kRawChunk ? per_tick - first : kRawChunk;
            complete = hil_read(g_raw, uint32_t(sizeof(uint16_t) * tc::kInputs * n));
            for (int s = 0; s < n && complete; ++s) app.sample(g_raw[s]);
        }
        if (!complete) break;
        // paced: exactly the bytes the host had written before this tick; free-running: whatever has arrived,
        // after a bounded wait when the application waits for host setpoints
        if (expected != 0xFFFFFFFFu) {
            while (g_rx_total != expected) receive_one(app);
        } else {
            for (uint32_t spin = 0; app.starved() && spin < 20000000u;)
                if (!receive_one(app)) ++spin;
            while (receive_one(app)) {
            }
        }
        app.tick();
        uint8_t reply[4 * tc::kInputs + 3];  // the commands, the mode, the faults (as the native SITL's)
        for (int k = 0; k < tc::kInputs; ++k)
            for (int i = 0; i < 4; ++i) reply[4 * k + i] = uint8_t(uint32_t(g_io.command_[k]) >> (8 * i));
        reply[4 * tc::kInputs] = uint8_t(app.mode());
        reply[4 * tc::kInputs + 1] = uint8_t(app.faults());
        reply[4 * tc::kInputs + 2] = uint8_t(app.faults() >> 8);
        hil_write(reply, sizeof(reply));
    }
    semihost(kSysExit, reinterpret_cast<const void*>(0x20026));  // ADP_Stopped_ApplicationExit: QEMU exits
    for (;;) {
    }
}

#endif
