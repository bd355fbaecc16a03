/* Memory map of the STM32F405/F446 image (both: >= 512 KB flash, 128 KB SRAM at 0x20000000).
   Flash sectors: 0 (16 KB) vectors; 1-2 (16 KB each) the two parameter slots; 3-5 (208 KB) code and the
   compiled-in weights; 6-7 (128 KB each) the two weight slots. Erasing a slot never touches code. */
ENTRY(reset_handler)

MEMORY
{
    VECTORS (rx)  : ORIGIN = 0x08000000, LENGTH = 16K
    CODE    (rx)  : ORIGIN = 0x0800C000, LENGTH = 208K
    RAM     (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}

_stack_top = ORIGIN(RAM) + LENGTH(RAM);

SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > VECTORS

    .text : {
        KEEP(*(.text.bench))  /* `host bench firmware` entry points of the QEMU image (bench.cpp) */
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
        __init_array_start = .;
        KEEP(*(SORT(.init_array.*)))
        KEEP(*(.init_array))
        __init_array_end = .;
        . = ALIGN(8);
    } > CODE

    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > CODE

    .data : {
        . = ALIGN(8);
        __data_start = .;
        *(.data .data.*)
        . = ALIGN(8);
        __data_end = .;
    } > RAM AT > CODE
    __data_load = LOADADDR(.data);

    .bss (NOLOAD) : {
        . = ALIGN(8);
        __bss_start = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(8);
        __bss_end = .;
    } > RAM AT > RAM  /* no load address in flash: nothing to copy, and loaders must not try */

    /* the main stack grows down from the top of RAM; keep at least 4 KB for it */
    ASSERT(__bss_end + 4096 <= _stack_top, "RAM overflow: no room for a 4 KB stack")
}
