//! ARM semihosting (the debugger's or QEMU's console and exit code) through
//! `cortex-m-semihosting`'s system calls, used by the emulator build and the on-chip test
//! images. On a real board without a debugger attached a semihosting call
//! is a `bkpt` that hard-faults, so the Discovery build never calls these.
//!
//! Operations (ARM "Semihosting for AArch32 and AArch64", v3.0): `SYS_WRITE0` (0x04) prints a
//! NUL-terminated string; `SYS_CLOCK` (0x10) and `SYS_TIME` (0x11) read the host's clocks (the
//! emulator's boot nonce); `SYS_EXIT_EXTENDED` (0x20) ends the session with an exit code, which
//! QEMU (`-semihosting-config enable=on`) returns as its own exit status. The crate's
//! `debug::exit` reports only success or failure (`SYS_EXIT`), so `exit` makes the
//! `SYS_EXIT_EXTENDED` call itself, through the crate's `syscall`.

use cortex_m_semihosting::{nr, syscall, syscall1};

/// SYS_EXIT_EXTENDED: exit with reason and sub-code (not among `cortex_m_semihosting::nr`).
const SYS_EXIT_EXTENDED: usize = 0x20;

/// The host's wall clock, seconds since 1970 (`SYS_TIME`).
pub fn time_seconds() -> u32 {
    // SAFETY: SYS_TIME takes no parameter block (r1 is ignored) and returns in r0.
    unsafe { syscall1(nr::TIME, 0) as u32 }
}

/// Centiseconds since the execution started (`SYS_CLOCK`; `u32::MAX` on an error).
pub fn clock_centiseconds() -> u32 {
    // SAFETY: SYS_CLOCK takes no parameter block (r1 must be 0) and returns in r0.
    unsafe { syscall1(nr::CLOCK, 0) as u32 }
}
/// ADP_Stopped_ApplicationExit: the application finished; the sub-code is the exit status.
const ADP_STOPPED_APPLICATION_EXIT: usize = 0x2_0026;

/// Prints `text` on the semihosting console.
pub fn write_str(text: &str) {
    let mut chunk = [0u8; 65];
    for piece in text.as_bytes().chunks(64) {
        let mut n = 0;
        for &b in piece {
            // A NUL inside the text would end SYS_WRITE0 early.
            chunk[n] = if b == 0 { b'?' } else { b };
            n += 1;
        }
        chunk[n] = 0;
        // SAFETY: `chunk` is a NUL-terminated buffer that lives across the call.
        unsafe { syscall1(nr::WRITE0, chunk.as_ptr() as usize) };
    }
}

/// Ends the program with `code` as QEMU's exit status (0 = success).
pub fn exit(code: u32) -> ! {
    let block = [ADP_STOPPED_APPLICATION_EXIT, code as usize];
    // SAFETY: `block` is the two-word parameter block SYS_EXIT_EXTENDED reads.
    unsafe { syscall(SYS_EXIT_EXTENDED, &block) };
    // Only reached when no semihosting host took the call.
    loop {
        cortex_m::asm::wfi();
    }
}

/// `core::fmt::Write` onto the semihosting console.
pub struct Console;

impl core::fmt::Write for Console {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        write_str(s);
        Ok(())
    }
}
