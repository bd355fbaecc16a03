// Bare-metal drivers of the STM32F4 port: clocks, 20 kHz ADC sampling, servo PWM, the serial port, the
// independent watchdog, the cycle counter and the internal flash behind the core's Flash interface.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "board_config.h"
#include "storage.h"

namespace board {

void init_clocks();          // HSE -> PLL -> 168 MHz, buses at /4 and /2, flash wait states
void init_pins();            // analog inputs, timer and USART alternate functions
void init_servos();          // 50 Hz PWM, 1 us resolution, every output low (no pulse) until set_servo_nm
void set_servo_nm(int servo, int32_t command_nm);
void servo_off(int servo);   // no pulse from the next 20 ms frame on: the servo stops driving
void start_sampling();       // TIM2 update (20 kHz) triggers ADC1's injected group of 3; JEOC interrupt
void read_samples(uint16_t out[tc::kInputs]);  // from inside the ADC interrupt
void init_cycle_counter();
uint32_t cycles();

// The protocol port: received bytes land in a ring from the RX interrupt; transmission drains another ring from the
// TX interrupt. One producer and one consumer per ring, so indices need no lock.
class SerialPort {
public:
    static constexpr size_t kRing = 2048;  // a power of two
    void init(uint32_t usart, int irq, bool on_apb2);
    bool pop(uint8_t* byte);
    // the whole block or nothing: a half-sent frame would only be discarded by the receiver
    bool write(const uint8_t* data, size_t len);
    void on_interrupt();
    uint32_t rx_overflows() const { return rx_overflows_; }
    uint32_t tx_dropped() const { return tx_dropped_; }

private:
    uint32_t usart_ = 0;
    volatile uint8_t rx_[kRing] = {}, tx_[kRing] = {};
    volatile uint32_t rx_head_ = 0, rx_tail_ = 0, tx_head_ = 0, tx_tail_ = 0;
    volatile uint32_t rx_overflows_ = 0, tx_dropped_ = 0;
};

// Independent watchdog from the 32 kHz LSI at 1 ms per count: short in normal running, lengthened while a flash
// sector erase stalls the CPU (128 KB take up to 2 s on the F4).
void watchdog_start(uint32_t timeout_ms);
void watchdog_set_timeout(uint32_t timeout_ms);
void watchdog_refresh();
constexpr uint32_t kWatchdogMs = 50, kWatchdogEraseMs = 4000;

// The storage sectors of the internal flash (see stm32f4.ld): index 0, 1 are the 16 KB parameter sectors 1 and 2,
// index 2, 3 the 128 KB weight sectors 6 and 7. Under QEMU, which has no flash controller, the same interface
// is backed by RAM (smaller weight sectors that still hold LSTM-64).
class InternalFlash : public tc::Flash {
public:
    size_t sector_size(size_t sector) const override;
    size_t sector_offset(size_t sector) const override;
    size_t sector_count() const override { return 4; }
    bool erase(size_t sector) override;
    bool program(size_t addr, const uint8_t* data, size_t len) override;
    const uint8_t* read(size_t addr) const override;
};
constexpr tc::StorageLayout kStorageLayout = {{2, 3}, 1, {0, 1}};

}  // namespace board
