// STM32F4 (F405/F446) and Cortex-M4 register addresses and bits this port uses (RM0090, RM0390, ARMv7-M ARM).
// Written out by hand because vendor headers (CMSIS, STM32Cube) are not part of this project.
#pragma once

#include <stdint.h>

namespace reg {

inline volatile uint32_t& at(uint32_t addr) { return *reinterpret_cast<volatile uint32_t*>(addr); }

// Cortex-M4 system control
constexpr uint32_t kScbIcsr = 0xE000ED04, kScbVtor = 0xE000ED08, kScbAircr = 0xE000ED0C, kScbShpr3 = 0xE000ED20;
constexpr uint32_t kScbCpacr = 0xE000ED88, kDemcr = 0xE000EDFC, kDwtCtrl = 0xE0001000, kDwtCyccnt = 0xE0001004;
constexpr uint32_t kNvicIser = 0xE000E100, kNvicIpr = 0xE000E400;
constexpr uint32_t kIcsrPendSvSet = 1u << 28;

// peripherals
constexpr uint32_t kTim2 = 0x40000000, kTim3 = 0x40000400, kTim4 = 0x40000800;
constexpr uint32_t kIwdg = 0x40003000, kUsart2 = 0x40004400, kUsart3 = 0x40004800, kPwr = 0x40007000;
constexpr uint32_t kUsart1 = 0x40011000, kAdc1 = 0x40012000, kAdcCommon = 0x40012300;
constexpr uint32_t kGpioA = 0x40020000, kGpioB = 0x40020400, kGpioC = 0x40020800;
constexpr uint32_t kRcc = 0x40023800, kFlash = 0x40023C00;

// RCC
constexpr uint32_t kRccCr = kRcc + 0x00, kRccPllcfgr = kRcc + 0x04, kRccCfgr = kRcc + 0x08;
constexpr uint32_t kRccAhb1enr = kRcc + 0x30, kRccApb1enr = kRcc + 0x40, kRccApb2enr = kRcc + 0x44;
constexpr uint32_t kRccCsr = kRcc + 0x74;
constexpr uint32_t kCrHseOn = 1u << 16, kCrHseRdy = 1u << 17, kCrHseByp = 1u << 18, kCrPllOn = 1u << 24,
                   kCrPllRdy = 1u << 25;

// FLASH interface
constexpr uint32_t kFlashAcr = kFlash + 0x00, kFlashKeyr = kFlash + 0x04, kFlashSr = kFlash + 0x0C,
                   kFlashCr = kFlash + 0x10;
constexpr uint32_t kFlashSrBsy = 1u << 16, kFlashSrErrors = 0xF2u;  // OPERR, WRPERR, PGAERR, PGPERR, PGSERR
constexpr uint32_t kFlashCrPg = 1u << 0, kFlashCrSer = 1u << 1, kFlashCrPsize32 = 2u << 8, kFlashCrStrt = 1u << 16,
                   kFlashCrLock = 1u << 31;
constexpr uint32_t kFlashBase = 0x08000000;

// GPIO (offsets)
constexpr uint32_t kGpioModer = 0x00, kGpioOspeedr = 0x08, kGpioAfrl = 0x20, kGpioAfrh = 0x24;

// general-purpose timers (offsets)
constexpr uint32_t kTimCr1 = 0x00, kTimCr2 = 0x04, kTimEgr = 0x14, kTimCcmr1 = 0x18, kTimCcmr2 = 0x1C,
                   kTimCcer = 0x20, kTimPsc = 0x28, kTimArr = 0x2C, kTimCcr1 = 0x34;

// ADC1
constexpr uint32_t kAdcSr = kAdc1 + 0x00, kAdcCr1 = kAdc1 + 0x04, kAdcCr2 = kAdc1 + 0x08, kAdcSmpr1 = kAdc1 + 0x0C,
                   kAdcSmpr2 = kAdc1 + 0x10, kAdcJsqr = kAdc1 + 0x38, kAdcJdr1 = kAdc1 + 0x3C, kAdcCcr = kAdcCommon + 0x04;
constexpr uint32_t kAdcSrJeoc = 1u << 2;
constexpr uint32_t kAdcStride = 0x100;  // ADC2 = ADC1 + 0x100: the same registers at this offset

// USART (offsets)
constexpr uint32_t kUsartSr = 0x00, kUsartDr = 0x04, kUsartBrr = 0x08, kUsartCr1 = 0x0C;
constexpr uint32_t kUsartSrRxne = 1u << 5, kUsartSrTxe = 1u << 7, kUsartSrOre = 1u << 3;
constexpr uint32_t kUsartCr1Ue = 1u << 13, kUsartCr1Te = 1u << 3, kUsartCr1Re = 1u << 2, kUsartCr1Rxneie = 1u << 5,
                   kUsartCr1Txeie = 1u << 7;

// IWDG
constexpr uint32_t kIwdgKr = kIwdg + 0x00, kIwdgPr = kIwdg + 0x04, kIwdgRlr = kIwdg + 0x08, kIwdgSr = kIwdg + 0x0C;

// interrupt numbers (the same on F405 and F446)
constexpr int kIrqAdc = 18, kIrqUsart1 = 37, kIrqUsart2 = 38, kIrqUsart3 = 39;

inline void nvic_enable(int irq, uint8_t priority) {
    *reinterpret_cast<volatile uint8_t*>(kNvicIpr + irq) = uint8_t(priority << 4);
    at(kNvicIser + 4 * (irq / 32)) = 1u << (irq % 32);
}

}  // namespace reg
