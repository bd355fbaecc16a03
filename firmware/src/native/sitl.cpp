// Software-in-the-loop port: the firmware application on the PC, lock-stepped with the simulator (host/sitl.py).
//
// Hardware channel (stdin/stdout, binary, little-endian): per control tick the simulator sends a uint32
// "serial bytes expected" (0xFFFFFFFF: whatever has arrived) and samples_per_tick x 3 uint16 raw ADC samples;
// the firmware answers with 3 int32 servo commands (nm; INT32_MIN: no pulse), the mode (u8) and the fault flags (u16). With a byte
// count the firmware first reads the serial port up to that many bytes in total, so every host message is
// handled in the tick the simulator says: paced runs are deterministic to the bit. The serial protocol runs on the file descriptor --serial-fd (a pty the
// simulator side created). Flash is a SimFlash image kept in --flash FILE across runs.
#include "sitl.h"

#include <errno.h>
#include <fcntl.h>
#include <stdint.h>
#include <sys/stat.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "app.h"
#include "firmware_identity.h"

namespace {

using SitlFlash = tc::SimFlash<16384, 8>;
SitlFlash g_flash;  // 128 KB: weight slots of 3 x 16 KB at sectors 0 and 3, parameters at 6 and 7
constexpr tc::StorageLayout kLayout = {{0, 3}, 3, {6, 7}};

class SitlIo : public tc::BoardIo {
public:
    explicit SitlIo(int fd) : fd_(fd) {}
    void write_servos(const int32_t command_nm[tc::kInputs]) override {
        for (int k = 0; k < tc::kInputs; ++k) command_[k] = command_nm[k];
    }
    // INT32_MIN in the reply: no pulse this tick (host/sitl.py leaves the simulated servo where it is)
    void servos_off() override {
        for (int k = 0; k < tc::kInputs; ++k) command_[k] = INT32_MIN;
    }
    void serial_write(const uint8_t* data, size_t len) override {
        // Like a UART with a reader that keeps up: wait briefly for a slow reader (lock-step with the host), but
        // when nobody drains the pty, drop frames instead of stalling the simulation, until someone reads again.
        // Paced, the host reads every frame and the run must not depend on how fast it does: wait for it, and drop
        // only once it has read nothing for kPacedStallMs (a host that is gone); free-running, kFreeStallMs.
        while (len > 0) {
            pollfd p = {fd_, POLLOUT, 0};
            if (poll(&p, 1, paced_ ? kPacedStallMs : unread_ ? 0 : kFreeStallMs) <= 0) {
                unread_ = true;
                ++dropped_;
                return;
            }
            unread_ = false;
            const ssize_t n = write(fd_, data, len);
            if (n <= 0) continue;
            data += n;
            len -= size_t(n);
        }
    }
    uint32_t dropped() const { return dropped_; }
    void set_paced(bool paced) { paced_ = paced; }
    uint32_t cycle_count() override {
        timespec ts;
        clock_gettime(CLOCK_MONOTONIC, &ts);
        return uint32_t(uint64_t(ts.tv_sec) * 1000000000u + uint64_t(ts.tv_nsec));
    }
    int32_t command_[tc::kInputs] = {};

private:
    static constexpr int kPacedStallMs = 60000;
    // free-running: a reader this late is gone, not slow (a loaded machine's Python reader lags by 0.2-0.5 s)
    static constexpr int kFreeStallMs = 2000;
    int fd_;
    bool paced_ = false;
    bool unread_ = false;
    uint32_t dropped_ = 0;
};

bool read_all(int fd, void* buf, size_t len) {
    uint8_t* p = static_cast<uint8_t*>(buf);
    while (len > 0) {
        const ssize_t n = read(fd, p, len);
        if (n <= 0) return false;
        p += n;
        len -= size_t(n);
    }
    return true;
}

bool write_all(int fd, const void* buf, size_t len) {
    const uint8_t* p = static_cast<const uint8_t*>(buf);
    while (len > 0) {
        const ssize_t n = write(fd, p, len);
        if (n <= 0) return false;
        p += n;
        len -= size_t(n);
    }
    return true;
}

constexpr size_t kFlashBytes = SitlFlash::kBytes;

// The --flash file is either absent (a new, erased flash, written on the first change) or a whole image this port
// wrote. Anything else (another file, a directory, a path whose folder is missing) is refused in one line and never
// touched: a file of the wrong size read as erased flash and then saved would be lost.
bool load_flash(const char* path) {
    struct stat st;
    if (stat(path, &st) != 0) {
        if (errno != ENOENT) {
            fprintf(stderr, "error: --flash %s: %s\n", path, strerror(errno));
            return false;
        }
        char dir[4096];
        snprintf(dir, sizeof(dir), "%s", path);
        char* slash = strrchr(dir, '/');
        const char* folder = slash ? (slash == dir ? "/" : (*slash = 0, dir)) : ".";
        struct stat ds;
        if (stat(folder, &ds) != 0 || !S_ISDIR(ds.st_mode)) {
            fprintf(stderr, "error: --flash %s: its folder %s does not exist\n", path, folder);
            return false;
        }
        return true;  // first run: erased flash
    }
    if (S_ISDIR(st.st_mode)) {
        fprintf(stderr, "error: --flash %s is a directory; name a file in it\n", path);
        return false;
    }
    if (!S_ISREG(st.st_mode) || size_t(st.st_size) != kFlashBytes) {
        fprintf(stderr, "error: --flash %s is not a SITL flash image (%lld bytes, an image has %zu); name a new file "
                "or one SITL wrote\n", path, (long long)st.st_size, kFlashBytes);
        return false;
    }
    FILE* f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "error: --flash %s: %s\n", path, strerror(errno));
        return false;
    }
    const size_t n = fread(g_flash.raw(), 1, kFlashBytes, f);
    fclose(f);
    if (n != kFlashBytes) {
        fprintf(stderr, "error: --flash %s: read %zu of %zu bytes\n", path, n, kFlashBytes);
        return false;
    }
    return true;
}

// Whole or as it was: the image goes to PATH.tmp, then replaces PATH; on any failure PATH is kept and PATH.tmp removed.
bool save_flash(const char* path) {
    char tmp[4096];
    snprintf(tmp, sizeof(tmp), "%s.tmp", path);
    FILE* f = fopen(tmp, "wb");
    if (!f) {
        fprintf(stderr, "error: cannot write the flash image %s: %s\n", tmp, strerror(errno));
        return false;
    }
    const bool written = fwrite(g_flash.raw(), 1, kFlashBytes, f) == kFlashBytes;
    const bool closed = fclose(f) == 0;
    if (!written || !closed || rename(tmp, path) != 0) {
        fprintf(stderr, "error: cannot save the flash image %s: %s\n", path, strerror(errno));
        remove(tmp);
        return false;
    }
    return true;
}

uint64_t g_rx_total = 0;

// Feed what the host has sent: exactly up to `expected` bytes in total when paced, else whatever is there
// (and, when the app waits for host setpoints, up to wait_ms for them).
void pump_serial(int fd, tc::App& app, int wait_ms, uint32_t expected) {
    uint8_t buf[512];
    const bool paced = expected != 0xFFFFFFFFu;
    for (;;) {
        size_t want = sizeof(buf);
        if (paced) {
            if (g_rx_total >= expected) return;
            want = size_t(expected - g_rx_total) < want ? size_t(expected - g_rx_total) : want;
        }
        pollfd p = {fd, POLLIN, 0};
        const int timeout = paced ? 5000 : app.starved() ? wait_ms : 0;
        if (poll(&p, 1, timeout) <= 0 || !(p.revents & POLLIN)) return;
        const ssize_t n = read(fd, buf, want);
        if (n <= 0) return;
        g_rx_total += uint64_t(n);
        for (ssize_t k = 0; k < n; ++k) app.receive(buf[k]);
    }
}

}  // namespace

int run_sitl(int argc, char** argv) {
    int serial_fd = -1, rate = 100, wait_ms = 2000;
    const char* flash_path = nullptr;
    for (int k = 2; k + 1 < argc; k += 2) {
        if (strcmp(argv[k], "--serial-fd") == 0) serial_fd = atoi(argv[k + 1]);
        else if (strcmp(argv[k], "--rate") == 0) rate = atoi(argv[k + 1]);
        else if (strcmp(argv[k], "--flash") == 0) flash_path = argv[k + 1];
        else if (strcmp(argv[k], "--wait-ms") == 0) wait_ms = atoi(argv[k + 1]);
        else {
            fprintf(stderr, "error: unknown sitl option %s\n", argv[k]);
            return 2;
        }
    }
    constexpr int kSampleRateHz = tc::limits::kSampleRateHz;
    if (serial_fd < 0 || rate < 1 || rate > kSampleRateHz || kSampleRateHz % rate != 0) {
        fprintf(stderr, "error: sitl needs --serial-fd FD and a --rate that divides %d Hz\n", kSampleRateHz);
        return 2;
    }
    if (flash_path && !load_flash(flash_path)) return 2;
    fcntl(serial_fd, F_SETFL, fcntl(serial_fd, F_GETFL) | O_NONBLOCK);  // writes wait only through poll()
    const int per_tick = kSampleRateHz / rate;
    SitlIo io(serial_fd);
    const tc::AppConfig config = {uint16_t(rate), uint32_t(kSampleRateHz), kFirmwareVersion, tc::compiled_weights(),
                                  tc::kCompiledWeightsSize, 4095, 1000000000u};  // cycle_count: nanoseconds
    static tc::App app(io, g_flash, kLayout, config);
    app.boot();
    const uint32_t cables = uint32_t(tc::kInputs);  // first record: the host sizes every later one by it
    if (!write_all(1, &cables, sizeof(cables))) return 0;
    static uint16_t raw[1000][tc::kInputs];
    uint32_t saved_writes = g_flash.writes();
    for (;;) {
        uint32_t head[2];  // bytes the host had written (paced) or 0xFFFFFFFF; flags (bit 0: this tick overran)
        if (!read_all(0, head, sizeof(head)) ||
            !read_all(0, raw, sizeof(uint16_t) * tc::kInputs * size_t(per_tick)))
            break;  // simulator closed
        const uint32_t expected = head[0];
        io.set_paced(expected != 0xFFFFFFFFu);
        if (head[1] & 1u) app.overrun();
        for (int s = 0; s < per_tick; ++s) app.sample(raw[s]);
        pump_serial(serial_fd, app, wait_ms, expected);
        app.tick();
        uint8_t reply[4 * tc::kInputs + 3];  // the commands (int32 nm), the mode, the faults (u16)
        memcpy(reply, io.command_, 4 * tc::kInputs);
        reply[4 * tc::kInputs] = uint8_t(app.mode());
        const uint16_t faults = app.faults();
        memcpy(reply + 4 * tc::kInputs + 1, &faults, 2);
        if (!write_all(1, reply, sizeof(reply))) break;
        if (flash_path && g_flash.writes() != saved_writes) {  // persist every flash change
            if (!save_flash(flash_path)) return 3;
            saved_writes = g_flash.writes();
        }
    }
    if (flash_path && !save_flash(flash_path)) return 3;
    return 0;
}
