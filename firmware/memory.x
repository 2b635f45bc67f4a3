/* STM32F407VG (STM32F4 Discovery), RM0090 §2.3 "Memory map" and §3.3 "Embedded flash memory".
 * The emulator (QEMU netduinoplus2, STM32F405RG) has the same flash and SRAM layout.
 * SRAM1 (112 KiB) and SRAM2 (16 KiB) are contiguous: 128 KiB at 0x2000_0000.
 * The 64 KiB CCM data RAM at 0x1000_0000 is not used. */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}

/* The stack grows down from the top of RAM (cortex-m-rt's default _stack_start).
 * Keep at least this much room between the end of the static data and the top of RAM. */
_min_stack_size = 16K;
ASSERT(_stack_start - __euninit >= _min_stack_size,
  "omniadrc firmware: static RAM leaves less than _min_stack_size for the stack");
