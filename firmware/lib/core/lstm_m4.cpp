// The LSTM step's inner loops in Cortex-M4 assembly (DSP extension); bit-exact with the portable C++ of lstm.h.
//
// Written by hand because they need all 14 registers: GCC spills the 64-bit sums and reloads the loop invariants
// (the C++ versions of these loops took 171 instructions per row pair and 92 per unit; these take 133 and ~60).
// The portable path stays the reference: the native build, the fuzzer and every blob that fails the bounds of
// TensionModel::rows_fit_32_bits run it, and tests compare both against host/fixedpoint.py.
#include "lstm.h"

#ifdef TC_DSP

namespace tc {
static_assert(sizeof(RowPair) == 36 && offsetof(RowPair, bias) == 12 && offsetof(RowPair, shift) == 28 &&
                  offsetof(RowPair, z) == 32,
              "the assembly's record offsets");
static_assert(sizeof(RowPass) == (kInputGroups > 1 ? 36 : 20) && sizeof(CellConstants) == 16 &&
                  sizeof(HiddenConstants) == 24,
              "the assembly's argument blocks");

ModelWorkspace& m4_workspace() {
    static ModelWorkspace workspace;
    return workspace;
}
}  // namespace tc

#define TC_STRING(x) #x
#define TC_EXPANDED(x) TC_STRING(x)

// clang-format off
asm(".equ INPUT_GROUPS, " TC_EXPANDED(TC_INPUT_GROUPS) "\n" R"(
    .syntax unified
    .thumb

@ a global Thumb function in its own section (the linker drops the unused ones), saving r4-r11 and lr
.macro FUNCTION_BEGIN name
    .pushsection .text.\name, "ax", %progbits
    .global \name
    .type \name, %function
    .thumb_func
\name:
    push {r4-r11, lr}
.endm
.macro FUNCTION_END name
    pop {r4-r11, pc}
    .size \name, . - \name
    .popsection
.endm

@ INPUTS3 x0, x1, x2: the two rows' sums r8:r9 and r10:r11 += their weights in r4-r6 (row 0's three, then row 1's,
@ as int16 pairs) times three inputs; r7 is scratch
.macro INPUTS3 x0, x1, x2
    sxth r7, r4
    smlal r8, r9, r7, \x0
    asr r7, r4, #16
    smlal r8, r9, r7, \x1
    sxth r7, r5
    smlal r8, r9, r7, \x2
    asr r7, r5, #16
    smlal r10, r11, r7, \x0
    sxth r7, r6
    smlal r10, r11, r7, \x1
    asr r7, r6, #16
    smlal r10, r11, r7, \x2
.endm

@ ROWS2 name, N, input, relu: pairs of matrix rows (N int16 each, consecutive in memory) against an N-vector h.
@ r0: RowPass {x_q15[3], first pair record, end record[, x_q15[3..5], their weights]}; r1: the first row; r2: h
@ (word aligned). With two input groups (4 to 6 cables) the second group's inputs and weight pointer sit above the
@ first five words on the stack.
@ Per pair: sums start at the records' bias + 2^(s-1); with `input`, + u . x_q15 (SMLAL); + w . h by SMLALD, per
@ 8 elements one LDM of h, one LDM of the first row, two LDRD of the second (at +2N bytes), eight SMLALD; then
@ (sum >> s) from the 32-bit halves, saturated to int16 (relu: to [0, 32767]), into the record's z.
.macro ROWS2 name, N, input, relu
    FUNCTION_BEGIN \name
  .if \input && INPUT_GROUPS > 1
    add r3, r0, #20
    ldm r3, {r4-r7}
    push {r4-r7}                  @ [sp + 20]: x_q15[3..5], their weights
  .endif
    ldm r0, {r4-r8}
    push {r4-r8}                  @ [sp]: x_q15[0..2], pair, end
    mov ip, r1                    @ ip: weights, row by row
    mov lr, r2                    @ lr: h
1:
  .if \input
    ldm sp, {r0-r3}               @ r0-r2: x_q15, r3: pair
    ldm r3, {r4-r6, r8-r11}       @ r4-r6: u (int16 pairs), r8:r9 and r10:r11: the biases
    INPUTS3 r0, r1, r2
    .if INPUT_GROUPS > 1
    ldr r3, [sp, #32]             @ the second group's weights of this pair
    ldrd r0, r1, [sp, #20]
    ldr r2, [sp, #28]
    ldm r3!, {r4-r6}
    str r3, [sp, #32]
    INPUTS3 r0, r1, r2
    .endif
  .else
    ldr r3, [sp, #12]
    ldrd r8, r9, [r3, #12]
    ldrd r10, r11, [r3, #20]
  .endif
  .rept \N / 8
    ldm lr!, {r0-r3}
    ldm ip!, {r4-r7}
    smlald r8, r9, r4, r0
    smlald r8, r9, r5, r1
    smlald r8, r9, r6, r2
    smlald r8, r9, r7, r3
    ldrd r4, r5, [ip, #(2 * \N - 16)]
    smlald r10, r11, r4, r0
    smlald r10, r11, r5, r1
    ldrd r4, r5, [ip, #(2 * \N - 8)]
    smlald r10, r11, r4, r2
    smlald r10, r11, r5, r3
  .endr
    sub lr, lr, #(2 * \N)
    add ip, ip, #(2 * \N)         @ past the second row
    ldr r3, [sp, #12]
    ldrb r0, [r3, #28]            @ s0, 32 - s0, s1, 32 - s1
    ldrb r1, [r3, #29]
    ldrb r2, [r3, #30]
    ldrb r4, [r3, #31]
    lsr r8, r8, r0
    lsl r9, r9, r1
    orr r8, r8, r9
    lsr r10, r10, r2
    lsl r11, r11, r4
    orr r10, r10, r11
  .if \relu
    usat r8, #15, r8
    usat r10, #15, r10
  .else
    ssat r8, #16, r8
    ssat r10, #16, r10
  .endif
    pkhbt r8, r8, r10, lsl #16
    str r8, [r3, #32]
    ldr r5, [sp, #16]
    add r3, r3, #36
    str r3, [sp, #12]
    cmp r3, r5
    bne 1b
  .if \input && INPUT_GROUPS > 1
    add sp, sp, #36
  .else
    add sp, sp, #20
  .endif
    FUNCTION_END \name
.endm

@ SEGMENT out, z, seg, table, round, t1, t2: out = the gate table's value at int16 z (seg 5: sigmoid, 4: tanh),
@ `round` holding 2^(seg-1); the segment word's low half is its left value, the high half its slope.
.macro SEGMENT out, z, seg, table, round, t1, t2
    asr \t1, \z, #\seg
    ldr \t1, [\table, \t1, lsl #2]
    and \t2, \z, #((1 << \seg) - 1)
    add \z, \round, \z, asr #31   @ half a step, less one below zero (mirrored segments round down)
    smlatb \t2, \t1, \t2, \z
    asr \t2, \t2, #\seg
    sxtah \out, \t2, \t1
.endm

@ CELLS name, H: c = sat32((f c + (i g + round) scale) >> 15) for every unit, two per turn.
@ r0: the first gate record (unit j's gate k is row kH + j: record (kH + j) / 2, z half j % 2); r1: c; r2: c end;
@ r3: CellConstants {sigmoid segments' middle, tanh segments' middle, scale, round}.
.macro CELL_UNIT H, zi
    ldrsh r8, [r0, #\zi]
    SEGMENT r8, r8, 5, r3, r5, r9, r10               @ i
    ldrsh r9, [r0, #(\zi + \H * 36)]
    SEGMENT r9, r9, 4, r4, lr, r10, r11              @ g
    mla r8, r8, r9, r7                               @ i g + round
    ldrsh r9, [r0, #(\zi + \H * 18)]
    SEGMENT r9, r9, 5, r3, r5, r10, r11              @ f
    ldr r10, [r1]
    smull r11, r12, r8, r6
    smlal r11, r12, r9, r10
    lsr r11, r11, #15
    orr r11, r11, r12, lsl #17
    ssat r10, #15, r12                               @ does the sum >> 15 fit 32 bits?
    cmp r10, r12
    bne .Lsaturate\@
.Lstore\@:
    str r11, [r1], #4
    .pushsection .text.tc_m4_cold, "ax", %progbits
.Lsaturate\@:
    asr r11, r12, #31                                @ beyond 32 bits: INT32_MIN or INT32_MAX by sign
    eor r11, r11, #0x80000000
    mvn r11, r11
    b .Lstore\@
    .popsection
.endm

.macro CELLS name, H
    FUNCTION_BEGIN \name
    ldr r4, [r3, #4]
    ldrd r6, r7, [r3, #8]
    ldr r3, [r3]
    mov r5, #16
    mov lr, #8
1:
    CELL_UNIT \H, 32
    CELL_UNIT \H, 34
    add r0, r0, #36
    cmp r1, r2
    bne 1b
    FUNCTION_END \name
.endm

@ HIDDEN name, H: h = sat16((o tanh(c) + 2^14) >> 15) for every unit, two per turn.
@ r0: the first gate record; r1: c; r2: h; r3: HiddenConstants {sigmoid middle, tanh middle, cell seg,
@ 2^seg - 1, 2^(seg-1), h end}. The cell's segment index is clamped to the table (slope 0 beyond its range).
.macro HIDDEN_UNIT H, zo
    ldrsh r8, [r0, #(\zo + \H * 54)]
    SEGMENT r8, r8, 5, r3, r5, r9, r10               @ o
    ldr r9, [r1], #4                                 @ c
    asr r10, r9, r6
    ssat r10, #12, r10
    ldr r10, [r4, r10, lsl #2]
    and r11, r9, r7
    add r12, lr, r9, asr #31
    asr r9, r10, #16
    mla r12, r9, r11, r12
    asr r12, r12, r6
    sxtah r9, r12, r10                               @ tanh(c)
    mul r9, r8, r9
    add r9, r9, #16384
    ssat r9, #16, r9, asr #15
    strh r9, [r2], #2
.endm

.macro HIDDEN name, H
    FUNCTION_BEGIN \name
    ldr r8, [r3, #20]
    push {r8}                                        @ [sp]: h end
    ldrd r4, r6, [r3, #4]
    ldrd r7, lr, [r3, #12]
    ldr r3, [r3]
    mov r5, #16
1:
    HIDDEN_UNIT \H, 32
    HIDDEN_UNIT \H, 34
    add r0, r0, #36
    ldr r8, [sp]
    cmp r2, r8
    bne 1b
    add sp, sp, #4
    FUNCTION_END \name
.endm

    ROWS2 tc_m4_gates_32, 32, 1, 0
    ROWS2 tc_m4_gates_64, 64, 1, 0
    ROWS2 tc_m4_head_32, 32, 0, 1
    ROWS2 tc_m4_head_64, 64, 0, 1
    CELLS tc_m4_cells_32, 32
    CELLS tc_m4_cells_64, 64
    HIDDEN tc_m4_hidden_32, 32
    HIDDEN tc_m4_hidden_64, 64
)");
// clang-format on

#endif  // TC_DSP
