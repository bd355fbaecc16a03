// Bare-metal drivers of the STM32F4 port (register-level; see registers.h for the sources of the addresses).
#include "board.h"

namespace board {

using reg::at;

namespace {
[[maybe_unused]] void gpio_mode(const Pin& p, uint32_t mode) {  // 0 input, 1 output, 2 alternate function, 3 analog
    volatile uint32_t& moder = at(p.port + reg::kGpioModer);
    moder = (moder & ~(3u << (2 * p.pin))) | (mode << (2 * p.pin));
    if (mode == 2) {
        volatile uint32_t& afr = at(p.port + (p.pin < 8 ? reg::kGpioAfrl : reg::kGpioAfrh));
        const int shift = 4 * (p.pin % 8);
        afr = (afr & ~(0xFu << shift)) | (uint32_t(p.af) << shift);
        at(p.port + reg::kGpioOspeedr) |= 2u << (2 * p.pin);  // fast edges for the link (kBaud, near 1 Mbaud)
    }
}

[[maybe_unused]] void wait_while(uint32_t addr, uint32_t mask) {
    while (at(addr) & mask) {
    }
}
}  // namespace

void init_clocks() {
#ifndef TC_BOARD_QEMU  // QEMU models no RCC: its ready flags never rise
    if (kConfig.hse_bypass) at(reg::kRccCr) |= reg::kCrHseByp;  // only writable while the HSE is off
    at(reg::kRccCr) |= reg::kCrHseOn;
    while (!(at(reg::kRccCr) & reg::kCrHseRdy)) {
    }
    // VCO input 1 MHz (M = HSE in MHz), VCO 336 MHz, SYSCLK = VCO / 2 = 168 MHz, USB/SDIO = VCO / 7 = 48 MHz
    const uint32_t m = kConfig.hse_hz / 1000000;
    at(reg::kRccPllcfgr) = m | (336u << 6) | (0u << 16) | (1u << 22) | (7u << 24);
    at(reg::kRccCr) |= reg::kCrPllOn;
    while (!(at(reg::kRccCr) & reg::kCrPllRdy)) {
    }
    at(reg::kFlashAcr) = 5u | (1u << 8) | (1u << 9) | (1u << 10);  // 5 wait states at 3.3 V, prefetch, I/D caches
    at(reg::kRccCfgr) = (5u << 10) | (4u << 13) | 2u;               // APB1 /4, APB2 /2, SYSCLK from the PLL
    while (((at(reg::kRccCfgr) >> 2) & 3u) != 2u) {
    }
#endif
    // clocks of what we use: GPIO A-C, TIM2-4, USART2/3 (APB1), USART1, ADC1 (APB2); QEMU ignores these writes
    at(reg::kRccAhb1enr) |= 0x7u;
    at(reg::kRccApb1enr) |= 0x7u | (1u << 17) | (1u << 18);
    at(reg::kRccApb2enr) |= (1u << 4) | (1u << 8) | (kAdcs > 1 ? 1u << 9 : 0u);  // ADC2 for six gauges
}

void init_pins() {
#ifndef TC_BOARD_QEMU  // no GPIO in QEMU's STM32F405
    for (const Pin& p : kConfig.adc_pin) gpio_mode(p, 3);
    for (const ServoChannel& s : kConfig.servo) gpio_mode(s.pin, 2);
    gpio_mode(kConfig.tx, 2);
    gpio_mode(kConfig.rx, 2);
#endif
}

void init_servos() {
    for (const ServoChannel& s : kConfig.servo) {
        const uint32_t t = s.timer;
        at(t + reg::kTimPsc) = kApb1TimerHz / 1000000 - 1;  // 1 MHz
        at(t + reg::kTimArr) = 20000 - 1;                   // 50 Hz frames
        const int ch = s.channel - 1;
        const uint32_t ccmr = t + (ch < 2 ? reg::kTimCcmr1 : reg::kTimCcmr2);
        const int shift = 8 * (ch % 2);
        at(ccmr) = (at(ccmr) & ~(0xFFu << shift)) | ((6u << 4 | 1u << 3) << shift);  // PWM mode 1, preload
        at(t + reg::kTimCcer) |= 1u << (4 * ch);
        // compare 0: the output stays low, no pulse. A mid-range first pulse (1500 us) drove every servo to 31 mm
        // of take-up at full speed at power-on, before the application had read the stored home
        at(t + reg::kTimCcr1 + 4 * ch) = 0;
        at(t + reg::kTimCr1) = 1u << 7;  // buffered period
        at(t + reg::kTimEgr) = 1u;      // load the prescaler and period now
        at(t + reg::kTimCr1) |= 1u;
    }
}

void set_servo_nm(int servo, int32_t command_nm) {
    int64_t us = kServoMinUs + command_nm / kServoNmPerUs;
    us = us < kServoMinUs ? kServoMinUs : us > kServoMaxUs ? kServoMaxUs : us;
    const ServoChannel& s = kConfig.servo[servo];
    at(s.timer + reg::kTimCcr1 + 4 * (s.channel - 1)) = uint32_t(us);  // takes effect at the next 20 ms frame
}

void servo_off(int servo) {
    const ServoChannel& s = kConfig.servo[servo];
    at(s.timer + reg::kTimCcr1 + 4 * (s.channel - 1)) = 0;  // PWM mode 1 with compare 0: never high
}

void start_sampling() {
    at(reg::kAdcCcr) = 1u << 16;  // ADC clock = APB2 / 4 = 21 MHz
    // each ADC converts three gauges per trigger; with six, ADC1 and ADC2 start on the same TIM2 edge and finish
    // together (the same sample times), and only the last, ADC2, interrupts
    for (int a = 0; a < kAdcs; ++a) {
        const uint32_t base = a * reg::kAdcStride;
        const uint8_t* ch = kConfig.adc_channel + 3 * a;
        uint32_t smpr1 = 0, smpr2 = 0;  // 84 cycles each: 3 x 4.6 us of the 50 us period
        for (int k = 0; k < 3; ++k) (ch[k] < 10 ? smpr2 : smpr1) |= 4u << (3 * (ch[k] % 10));
        at(base + reg::kAdcSmpr1) = smpr1;
        at(base + reg::kAdcSmpr2) = smpr2;
        // injected group of 3: with JL = 2 the ADC converts JSQ2, JSQ3, JSQ4 into JDR1, JDR2, JDR3
        at(base + reg::kAdcJsqr) = (2u << 20) | (uint32_t(ch[0]) << 5) | (uint32_t(ch[1]) << 10) |
                                   (uint32_t(ch[2]) << 15);
        at(base + reg::kAdcCr1) = (1u << 8) | (a == kAdcs - 1 ? 1u << 7 : 0u);  // scan; JEOC interrupt on the last
        at(base + reg::kAdcCr2) = 1u | (1u << 20) | (3u << 16);                // on, rising edge of TIM2 TRGO
    }
    reg::nvic_enable(reg::kIrqAdc, 0);
    at(reg::kTim2 + reg::kTimPsc) = 0;
    at(reg::kTim2 + reg::kTimArr) = kApb1TimerHz / kSampleRateHz - 1;
    at(reg::kTim2 + reg::kTimCr2) = 2u << 4;  // TRGO on update
    at(reg::kTim2 + reg::kTimCr1) = 1u;
}

void read_samples(uint16_t out[tc::kInputs]) {
    for (int a = 0; a < kAdcs; ++a) {
        const uint32_t base = a * reg::kAdcStride;
        while (!(at(base + reg::kAdcSr) & reg::kAdcSrJeoc)) {
        }  // ADC1 ends with ADC2, whose interrupt this is: no wait in practice
        at(base + reg::kAdcSr) = ~reg::kAdcSrJeoc;  // rc_w0
        for (int k = 0; k < 3; ++k) out[3 * a + k] = uint16_t(at(base + reg::kAdcJdr1 + 4 * k));
    }
}

void init_cycle_counter() {
#ifndef TC_BOARD_QEMU  // QEMU has no DWT
    at(reg::kDemcr) |= 1u << 24;
    at(reg::kDwtCyccnt) = 0;
    at(reg::kDwtCtrl) |= 1u;
#endif
}

uint32_t cycles() {
#ifdef TC_BOARD_QEMU
    return 0;  // instruction counts come from `host bench firmware` instead
#else
    return at(reg::kDwtCyccnt);
#endif
}

void SerialPort::init(uint32_t usart, int irq, bool on_apb2) {
    usart_ = usart;
    const uint32_t clock = on_apb2 ? kApb2Hz : kApb1Hz;
    at(usart + reg::kUsartBrr) = (clock + kBaud / 2) / kBaud;  // 16x oversampling: mantissa and fraction in one
    at(usart + reg::kUsartCr1) = reg::kUsartCr1Ue | reg::kUsartCr1Te | reg::kUsartCr1Re | reg::kUsartCr1Rxneie;
    reg::nvic_enable(irq, 1);
}

bool SerialPort::pop(uint8_t* byte) {
    const uint32_t tail = rx_tail_;
    if (tail == rx_head_) return false;
    *byte = rx_[tail % kRing];
    rx_tail_ = tail + 1;
    return true;
}

bool SerialPort::write(const uint8_t* data, size_t len) {
#ifdef TC_BOARD_QEMU
    // QEMU's USART raises no TXE interrupt (its transmit is synchronous): write through
    for (size_t k = 0; k < len; ++k) {
        while (!(at(usart_ + reg::kUsartSr) & reg::kUsartSrTxe)) {
        }
        at(usart_ + reg::kUsartDr) = data[k];
    }
    return true;
#endif
    const uint32_t head = tx_head_;
    if (len > kRing - (head - tx_tail_)) {
        ++tx_dropped_;
        return false;
    }
    for (size_t k = 0; k < len; ++k) tx_[(head + k) % kRing] = data[k];
    tx_head_ = head + uint32_t(len);
    at(usart_ + reg::kUsartCr1) |= reg::kUsartCr1Txeie;
    return true;
}

void SerialPort::on_interrupt() {
    const uint32_t sr = at(usart_ + reg::kUsartSr);
    if (sr & (reg::kUsartSrRxne | reg::kUsartSrOre)) {
        const uint8_t b = uint8_t(at(usart_ + reg::kUsartDr));  // reading DR also clears an overrun
        const uint32_t head = rx_head_;
        if (head - rx_tail_ < kRing) {
            rx_[head % kRing] = b;
            rx_head_ = head + 1;
        } else {
            ++rx_overflows_;  // the framing layer will see a bad frame and count it
        }
    }
    if ((sr & reg::kUsartSrTxe) && (at(usart_ + reg::kUsartCr1) & reg::kUsartCr1Txeie)) {
        const uint32_t tail = tx_tail_;
        if (tail == tx_head_) {
            at(usart_ + reg::kUsartCr1) &= ~reg::kUsartCr1Txeie;
        } else {
            at(usart_ + reg::kUsartDr) = tx_[tail % kRing];
            tx_tail_ = tail + 1;
        }
    }
}

void watchdog_start(uint32_t timeout_ms) {
#ifndef TC_BOARD_QEMU  // QEMU has no IWDG
    at(reg::kIwdgKr) = 0xCCCC;
    watchdog_set_timeout(timeout_ms);
#else
    (void)timeout_ms;
#endif
}

void watchdog_set_timeout(uint32_t timeout_ms) {
#ifndef TC_BOARD_QEMU
    wait_while(reg::kIwdgSr, 3u);  // a previous prescaler/reload update still in progress
    at(reg::kIwdgKr) = 0x5555;
    at(reg::kIwdgPr) = 3;  // LSI / 32: about 1 ms per count
    at(reg::kIwdgRlr) = timeout_ms > 4095 ? 4095 : timeout_ms;
    at(reg::kIwdgKr) = 0xAAAA;
#else
    (void)timeout_ms;
#endif
}

void watchdog_refresh() {
#ifndef TC_BOARD_QEMU
    at(reg::kIwdgKr) = 0xAAAA;
#endif
}

// ---- storage sectors ----
namespace {
struct Sector {
    uint32_t offset, size;
    uint8_t number;  // the hardware sector
};
#ifdef TC_BOARD_QEMU
constexpr Sector kSectors[4] = {{0, 1024, 1}, {1024, 1024, 2}, {2048, 44 * 1024, 6}, {2048 + 44 * 1024, 44 * 1024, 7}};
alignas(8) uint8_t g_ram_flash[2048 + 88 * 1024];
bool g_ram_flash_erased = false;
#else
constexpr Sector kSectors[4] = {
    {0x4000, 16 * 1024, 1}, {0x8000, 16 * 1024, 2}, {0x40000, 128 * 1024, 6}, {0x60000, 128 * 1024, 7}};

bool flash_done() {
    wait_while(reg::kFlashSr, reg::kFlashSrBsy);
    const bool ok = (at(reg::kFlashSr) & reg::kFlashSrErrors) == 0;
    at(reg::kFlashSr) = reg::kFlashSrErrors;  // rc_w1
    return ok;
}
void flash_unlock() {
    if (at(reg::kFlashCr) & reg::kFlashCrLock) {
        at(reg::kFlashKeyr) = 0x45670123;
        at(reg::kFlashKeyr) = 0xCDEF89AB;
    }
}
#endif
}  // namespace

size_t InternalFlash::sector_size(size_t sector) const { return sector < 4 ? kSectors[sector].size : 0; }
size_t InternalFlash::sector_offset(size_t sector) const { return sector < 4 ? kSectors[sector].offset : 0; }

const uint8_t* InternalFlash::read(size_t addr) const {
#ifdef TC_BOARD_QEMU
    if (!g_ram_flash_erased) {  // a fresh boot of the emulator: erased flash
        for (uint8_t& b : g_ram_flash) b = 0xFF;
        g_ram_flash_erased = true;
    }
    return g_ram_flash + addr;
#else
    return reinterpret_cast<const uint8_t*>(reg::kFlashBase + addr);
#endif
}

bool InternalFlash::erase(size_t sector) {
    if (sector >= 4) return false;
#ifdef TC_BOARD_QEMU
    uint8_t* p = const_cast<uint8_t*>(read(kSectors[sector].offset));
    for (uint32_t k = 0; k < kSectors[sector].size; ++k) p[k] = 0xFF;
    return true;
#else
    // the CPU stalls on every flash fetch until the erase ends; the servo timers keep their pulses meanwhile
    watchdog_set_timeout(kWatchdogEraseMs);
    flash_unlock();
    wait_while(reg::kFlashSr, reg::kFlashSrBsy);
    at(reg::kFlashCr) = reg::kFlashCrSer | (uint32_t(kSectors[sector].number) << 3) | reg::kFlashCrPsize32;
    at(reg::kFlashCr) |= reg::kFlashCrStrt;
    const bool ok = flash_done();
    at(reg::kFlashCr) = reg::kFlashCrLock;
    watchdog_set_timeout(kWatchdogMs);
    watchdog_refresh();
    const uint8_t* p = read(kSectors[sector].offset);
    for (uint32_t k = 0; ok && k < kSectors[sector].size; k += 4)
        if (*reinterpret_cast<const volatile uint32_t*>(p + k) != 0xFFFFFFFFu) return false;
    return ok;
#endif
}

bool InternalFlash::program(size_t addr, const uint8_t* data, size_t len) {
    bool inside = false;
    for (const Sector& s : kSectors) inside |= addr >= s.offset && addr + len <= s.offset + s.size;
    if (!inside) return false;
    const uint8_t* cur = read(addr);
    for (size_t k = 0; k < len; ++k)
        if ((cur[k] & data[k]) != data[k]) return false;  // would need a 0 bit to become 1
#ifdef TC_BOARD_QEMU
    uint8_t* p = const_cast<uint8_t*>(cur);
    for (size_t k = 0; k < len; ++k) p[k] &= data[k];
    return true;
#else
    // byte programming (x8) accepts any address and length; 16 us a byte is 0.7 s for LSTM-64's weights
    flash_unlock();
    bool ok = true;
    at(reg::kFlashCr) = reg::kFlashCrPg;  // PSIZE x8
    volatile uint8_t* dst = reinterpret_cast<volatile uint8_t*>(reg::kFlashBase + addr);
    for (size_t k = 0; ok && k < len; ++k) {
        dst[k] = data[k];
        ok = flash_done() && dst[k] == data[k];
    }
    at(reg::kFlashCr) = reg::kFlashCrLock;
    return ok;
#endif
}

}  // namespace board
