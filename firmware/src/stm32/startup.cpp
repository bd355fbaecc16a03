// Reset handler and vector table of the STM32F4 image: copy .data, clear .bss, enable the FPU, run constructors.
#include <stdint.h>

#include "registers.h"

extern "C" {
extern uint32_t __data_start, __data_end, __data_load, __bss_start, __bss_end, _stack_top;
extern void (*__init_array_start[])(), (*__init_array_end[])();
int main();
void reset_handler();
void default_handler();
void hard_fault_handler();
void PendSV_Handler() __attribute__((weak, alias("default_handler")));
void SysTick_Handler() __attribute__((weak, alias("default_handler")));
void ADC_IRQHandler() __attribute__((weak, alias("default_handler")));
void USART1_IRQHandler() __attribute__((weak, alias("default_handler")));
void USART2_IRQHandler() __attribute__((weak, alias("default_handler")));
void USART3_IRQHandler() __attribute__((weak, alias("default_handler")));
}

void reset_handler() {
    reg::at(reg::kScbCpacr) |= 0xFu << 20;  // CP10, CP11 full access before any floating-point instruction
    asm volatile("dsb\n isb" ::: "memory");
    const uint32_t* src = &__data_load;
    for (uint32_t* dst = &__data_start; dst < &__data_end;) *dst++ = *src++;
    for (uint32_t* dst = &__bss_start; dst < &__bss_end;) *dst++ = 0;
    for (auto f = __init_array_start; f < __init_array_end; ++f) (*f)();
    main();
    for (;;) {
    }
}

// An unexpected interrupt or a fault: stop here. The servo timers keep their last pulse (the robot holds) and the
// independent watchdog, no longer refreshed, resets the board into its boot mode.
void default_handler() {
    for (;;) {
    }
}
void hard_fault_handler() { default_handler(); }

namespace {
using Handler = void (*)();
constexpr int kIrqs = 97;  // F446 has 97 interrupt lines, F405 82: the table covers both
struct VectorTable {
    uint32_t* stack;
    Handler system[15];
    Handler irq[kIrqs];
};

constexpr VectorTable make_table() {
    VectorTable t = {&_stack_top, {}, {}};
    t.system[0] = reset_handler;
    for (int k = 1; k < 15; ++k) t.system[k] = default_handler;
    t.system[2] = hard_fault_handler;  // exception 3
    t.system[13] = PendSV_Handler;      // exception 14
    t.system[14] = SysTick_Handler;     // exception 15
    for (int k = 6; k < 10; ++k) t.system[k] = nullptr;  // reserved (exceptions 7-10)
    t.system[12] = nullptr;                               // reserved (exception 13)
    for (int k = 0; k < kIrqs; ++k) t.irq[k] = default_handler;
    t.irq[reg::kIrqAdc] = ADC_IRQHandler;
    t.irq[reg::kIrqUsart1] = USART1_IRQHandler;
    t.irq[reg::kIrqUsart2] = USART2_IRQHandler;
    t.irq[reg::kIrqUsart3] = USART3_IRQHandler;
    return t;
}
}  // namespace

__attribute__((section(".isr_vector"), used)) const VectorTable g_vectors = make_table();
