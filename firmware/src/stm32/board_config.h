// Per-board pin-out and clock source: the only place that differs between the supported STM32F4 boards.
// The README's wiring table is this file in words.
#pragma once

#include <stdint.h>

#include "generated/formats.h"
#include "generated/limits.h"
#include "generated/protocol.h"
#include "registers.h"

namespace board {

// Three gauges are ADC1's injected group; six are ADC1's and ADC2's, both started by the same TIM2 trigger.
static_assert(tc::kInputs == 3 || tc::kInputs == 6, "the STM32 ports wire 3 or 6 cables (-DTC_CABLES=3 or 6)");
inline constexpr int kAdcs = tc::kInputs / 3;

struct Pin {
    uint32_t port;  // GPIO base address
    uint8_t pin;
    uint8_t af;  // alternate function number (0 for analog inputs)
};

struct ServoChannel {
    Pin pin;
    uint32_t timer;   // TIM3 or TIM4 (on APB1, 84 MHz timer clock)
    uint8_t channel;  // 1..4
};

struct Config {
    uint32_t hse_hz;  // crystal or ST-LINK clock
    bool hse_bypass;  // an external clock signal instead of a crystal
    uint8_t adc_channel[tc::kInputs];  // cables 1-3 on ADC1, 4-6 on ADC2
    Pin adc_pin[tc::kInputs];
    ServoChannel servo[tc::kInputs];
    uint32_t usart;  // the protocol port
    int usart_irq;
    bool usart_on_apb2;  // USART1/6 run from the 84 MHz APB2 clock, the others from the 42 MHz APB1
    Pin tx, rx;
};

#if defined(TC_BOARD_NUCLEO_F446RE) && TC_CABLES == 3
// NUCLEO-F446RE: 8 MHz from the ST-LINK's MCO; the protocol on USART2, which is the ST-LINK virtual COM port (USB).
// Gauges on Arduino A0, A1, A2 (PA0, PA1, PA4); servos on D5, D4, A3 (PB4, PB5, PB0: TIM3 channels 1-3).
constexpr Config kConfig = {
    8000000, true, {0, 1, 4},
    {{reg::kGpioA, 0, 0}, {reg::kGpioA, 1, 0}, {reg::kGpioA, 4, 0}},
    {{{reg::kGpioB, 4, 2}, reg::kTim3, 1}, {{reg::kGpioB, 5, 2}, reg::kTim3, 2}, {{reg::kGpioB, 0, 2}, reg::kTim3, 3}},
    reg::kUsart2, reg::kIrqUsart2, false, {reg::kGpioA, 2, 7}, {reg::kGpioA, 3, 7}};
#elif defined(TC_BOARD_NUCLEO_F446RE) && TC_CABLES == 6
// NUCLEO-F446RE, two segments: gauges on Arduino A0-A5 (PA0, PA1, PA4 on ADC1; PB0, PC1, PC0 on ADC2: channels 8,
// 11, 10); servos on D5, D4 and the morpho pins PC8, PC9 (TIM3 channels 1-4), D10 and PB7 (TIM4 channels 1-2).
constexpr Config kConfig = {
    8000000, true, {0, 1, 4, 8, 11, 10},
    {{reg::kGpioA, 0, 0}, {reg::kGpioA, 1, 0}, {reg::kGpioA, 4, 0}, {reg::kGpioB, 0, 0}, {reg::kGpioC, 1, 0},
     {reg::kGpioC, 0, 0}},
    {{{reg::kGpioB, 4, 2}, reg::kTim3, 1}, {{reg::kGpioB, 5, 2}, reg::kTim3, 2}, {{reg::kGpioC, 8, 2}, reg::kTim3, 3},
     {{reg::kGpioC, 9, 2}, reg::kTim3, 4}, {{reg::kGpioB, 6, 2}, reg::kTim4, 1}, {{reg::kGpioB, 7, 2}, reg::kTim4, 2}},
    reg::kUsart2, reg::kIrqUsart2, false, {reg::kGpioA, 2, 7}, {reg::kGpioA, 3, 7}};
#elif defined(TC_BOARD_FEATHER_F405) && TC_CABLES == 3
// Adafruit Feather STM32F405 Express: 12 MHz crystal; the protocol on USART3 at the TX/RX pins (PB10/PB11) through
// a 3.3 V USB-serial adapter. Gauges on A0, A1, A2 (PA4, PA5, PA6); servos on D5, D6 (PC6, PC7: TIM3 channels
// 1-2) and D9 (PB8: TIM4 channel 3).
constexpr Config kConfig = {
    12000000, false, {4, 5, 6},
    {{reg::kGpioA, 4, 0}, {reg::kGpioA, 5, 0}, {reg::kGpioA, 6, 0}},
    {{{reg::kGpioC, 6, 2}, reg::kTim3, 1}, {{reg::kGpioC, 7, 2}, reg::kTim3, 2}, {{reg::kGpioB, 8, 2}, reg::kTim4, 3}},
    reg::kUsart3, reg::kIrqUsart3, false, {reg::kGpioB, 10, 7}, {reg::kGpioB, 11, 7}};
#elif defined(TC_BOARD_FEATHER_F405) && TC_CABLES == 6
// Feather STM32F405, two segments: gauges on A0-A5 (PA4, PA5, PA6 on ADC1; PA7, PC4, PC5 on ADC2: channels 7, 14,
// 15); servos on D5, D6 (TIM3 channels 1-2), D9, D10 (PB8, PB9: TIM4 channels 3-4), SCL and SDA (PB6, PB7: TIM4
// channels 1-2), so the I2C header is given up to the servos.
constexpr Config kConfig = {
    12000000, false, {4, 5, 6, 7, 14, 15},
    {{reg::kGpioA, 4, 0}, {reg::kGpioA, 5, 0}, {reg::kGpioA, 6, 0}, {reg::kGpioA, 7, 0}, {reg::kGpioC, 4, 0},
     {reg::kGpioC, 5, 0}},
    {{{reg::kGpioC, 6, 2}, reg::kTim3, 1}, {{reg::kGpioC, 7, 2}, reg::kTim3, 2}, {{reg::kGpioB, 8, 2}, reg::kTim4, 3},
     {{reg::kGpioB, 9, 2}, reg::kTim4, 4}, {{reg::kGpioB, 6, 2}, reg::kTim4, 1}, {{reg::kGpioB, 7, 2}, reg::kTim4, 2}},
    reg::kUsart3, reg::kIrqUsart3, false, {reg::kGpioB, 10, 7}, {reg::kGpioB, 11, 7}};
#elif defined(TC_BOARD_QEMU)
// qemu-system-arm -M netduinoplus2 (STM32F405): the protocol on USART1 (QEMU's first -serial), the simulated
// sensors and servos on USART2 (the second -serial); pins and clocks are not modelled, so any count takes the first
// pins of the list.
constexpr Pin kQemuPins[6] = {{reg::kGpioA, 0, 0}, {reg::kGpioA, 1, 0}, {reg::kGpioA, 2, 0},
                              {reg::kGpioA, 3, 0}, {reg::kGpioA, 4, 0}, {reg::kGpioA, 5, 0}};
constexpr ServoChannel kQemuServos[6] = {{{reg::kGpioB, 4, 2}, reg::kTim3, 1}, {{reg::kGpioB, 5, 2}, reg::kTim3, 2},
                                         {{reg::kGpioB, 0, 2}, reg::kTim3, 3}, {{reg::kGpioB, 1, 2}, reg::kTim3, 4},
                                         {{reg::kGpioB, 6, 2}, reg::kTim4, 1}, {{reg::kGpioB, 7, 2}, reg::kTim4, 2}};
constexpr Config kConfig = {
    8000000, false,
#if TC_CABLES == 3
    {0, 1, 2}, {kQemuPins[0], kQemuPins[1], kQemuPins[2]}, {kQemuServos[0], kQemuServos[1], kQemuServos[2]},
#else
    {0, 1, 2, 3, 4, 5}, {kQemuPins[0], kQemuPins[1], kQemuPins[2], kQemuPins[3], kQemuPins[4], kQemuPins[5]},
    {kQemuServos[0], kQemuServos[1], kQemuServos[2], kQemuServos[3], kQemuServos[4], kQemuServos[5]},
#endif
    reg::kUsart1, reg::kIrqUsart1, true, {reg::kGpioA, 9, 7}, {reg::kGpioA, 10, 7}};
#else
#error "define the board: TC_BOARD_NUCLEO_F446RE, TC_BOARD_FEATHER_F405 or TC_BOARD_QEMU (see platformio.ini)"
#endif

constexpr uint32_t kSysclkHz = 168000000;
constexpr uint32_t kApb1Hz = kSysclkHz / 4, kApb2Hz = kSysclkHz / 2, kApb1TimerHz = 2 * kApb1Hz;
// the protocol's line rate from firmware/protocol/messages.toml (link_baud), the host's default too: 1 kHz
// telemetry is ~90 kB/s. The divider the UART gets must land within 2 % of it on either bus clock.
constexpr uint32_t kBaud = tc::msg::kLinkBaud;
constexpr bool baud_reachable(uint32_t clock) {
    const uint32_t brr = (clock + kBaud / 2) / kBaud;  // as SerialPort::init rounds it (16x oversampling)
    const uint64_t actual = clock / brr, error = actual > kBaud ? actual - kBaud : kBaud - actual;
    return brr >= 16 && error * 50 <= kBaud;
}
static_assert(baud_reachable(kApb1Hz) && baud_reachable(kApb2Hz), "link_baud is beyond 2 % of what the UART makes");
constexpr uint32_t kSampleRateHz = uint32_t(tc::limits::kSampleRateHz);  // firmware/protocol/messages.toml
constexpr uint16_t kControlRateHz = 1000;

// Servo pulse for a cable command: the paper's 20 mm wheel turns 180 degrees over 62.8 mm of cable, which a
// 500-2500 us servo covers; commands are clamped into that range.
constexpr int32_t kServoMinUs = 500, kServoMaxUs = 2500;
constexpr int64_t kServoNmPerUs = 31416;  // pi * 20 mm / 2000 us

}  // namespace board
