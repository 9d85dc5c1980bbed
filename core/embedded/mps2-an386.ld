/* Memory of QEMU's mps2-an386 (Arm MPS2 with the AN386 image, a Cortex-M4F):
 * 4 MiB of ZBT SSRAM1 at 0x00000000 stands for the flash (code and constants, the vector table first)
 * and 4 MiB of SSRAM2/3 at 0x20000000 for the RAM (data, bss, heap of the test programs, stack at the top). */
ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

__stack_top = ORIGIN(RAM) + LENGTH(RAM);

SECTIONS
{
    .vectors : { KEEP(*(.vectors)) } > FLASH
    .text : {
        *(.text .text.*)
        KEEP(*(.init)) KEEP(*(.fini))
    } > FLASH
    .rodata : { *(.rodata .rodata.*) . = ALIGN(8); } > FLASH
    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > FLASH
    .ARM.exidx : { __exidx_start = .; *(.ARM.exidx* .gnu.linkonce.armexidx.*) __exidx_end = .; } > FLASH
    .init_array : { PROVIDE_HIDDEN(__init_array_start = .); KEEP(*(SORT(.init_array.*))) KEEP(*(.init_array)) PROVIDE_HIDDEN(__init_array_end = .); } > FLASH
    .fini_array : { PROVIDE_HIDDEN(__fini_array_start = .); KEEP(*(SORT(.fini_array.*))) KEEP(*(.fini_array)) PROVIDE_HIDDEN(__fini_array_end = .); } > FLASH
    __data_load = LOADADDR(.data);
    .data : ALIGN(8) { __data_start = .; *(.data .data.*) . = ALIGN(8); __data_end = .; } > RAM AT > FLASH
    .bss (NOLOAD) : ALIGN(8) { __bss_start__ = .; *(.bss .bss.* COMMON) . = ALIGN(8); __bss_end__ = .; } > RAM
    . = ALIGN(8);
    end = .;          /* the heap (newlib's _sbrk) grows from here towards the stack */
    PROVIDE(_end = .);
}
