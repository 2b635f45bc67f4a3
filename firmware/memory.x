/* STM32F407VG (STM32F4 Discovery), RM0090 §2.3 "Memory map" and §3.3 "Embedded flash memory".
 * The emulator (QEMU netduinoplus2, STM32F405RG) has the same flash and SRAM layout.
 * SRAM1 (112 KiB) and SRAM2 (16 KiB) are contiguous: 128 KiB at 0x2000_0000.
 * The 64 KiB CCM data RAM at 0x1000_0000 is not used. */
MEMORY
{
  /* Sectors 0-10 (896 KiB). Sector 11 (128 KiB at 0x080E0000, the last one) holds the link
   * key (its first 32 bytes; docs/security.md): never part of an image, so flashing an image
   * (which erases only the sectors it covers) keeps the key, and the key is written alone
   * through the debug probe. */
  FLASH : ORIGIN = 0x08000000, LENGTH = 896K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}

/* The firmware reads the key here (src/board/stm32.rs, KEY_SECTOR_ADDRESS). */
_link_key_sector = 0x080E0000;
ASSERT(ORIGIN(FLASH) + LENGTH(FLASH) <= _link_key_sector,
  "omniadrc firmware: the image must stay out of the link key sector (sector 11)");

/* The stack grows down from the top of RAM (cortex-m-rt's default _stack_start).
 * Keep at least this much room between the end of the static data and the top of RAM. */
_min_stack_size = 16K;
ASSERT(_stack_start - __euninit >= _min_stack_size,
  "omniadrc firmware: static RAM leaves less than _min_stack_size for the stack");
