//! Build script of the firmware: puts `memory.x` on the linker search path for
//! cortex-m-rt's `link.x`, and turns the build-time settings into constants.
//!
//! Build-time settings (environment variables, read when the firmware is compiled):
//! - `OMNIADRC_LINK_BAUD`: baud rate of the link UART on the real board (default 115200).
//! - `OMNIADRC_LINK_PINS`: `usart2-pa2-pa3` (default) or `usart3-pd8-pd9`.
//! - `OMNIADRC_ENCODER_CPR`: encoder counts per wheel revolution, all four quadrature edges,
//!   after the gearbox (default 1920: Pololu 37D 64 CPR motor encoder × 30:1 gearbox).
//!
//! The emulator build always uses USART1 (QEMU's first `-serial`) and ignores both.

use std::env;
use std::fs;
use std::path::PathBuf;

/// Default baud rate of the link UART.
const DEFAULT_BAUD: u32 = 115_200;
/// Default encoder counts per wheel revolution.
const DEFAULT_ENCODER_CPR: u32 = 1_920;

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));

    fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x to OUT_DIR");
    // The device interrupt vector table and its `device.x` (weak aliases of every interrupt to
    // `DefaultHandler`) come from the stm32f4 PAC's `rt` feature, whose build script puts
    // `device.x` on the linker search path. An older build of this project wrote an empty
    // one into OUT_DIR, which is searched first and would hide the PAC's: remove it.
    match fs::remove_file(out.join("device.x")) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => fail(&format!(
            "remove the stale {}: {e}",
            out.join("device.x").display()
        )),
    }
    println!("cargo:rustc-link-search={}", out.display());
    // cortex-m-rt's linker script (it INCLUDEs memory.x and device.x). Given here rather than
    // in .cargo/config.toml rustflags, which a RUSTFLAGS variable would silently replace.
    println!("cargo:rustc-link-arg-bins=-Tlink.x");
    println!("cargo:rustc-link-arg-bins=--nmagic");
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");

    println!("cargo:rerun-if-env-changed=OMNIADRC_LINK_BAUD");
    println!("cargo:rerun-if-env-changed=OMNIADRC_LINK_PINS");
    println!("cargo:rerun-if-env-changed=OMNIADRC_ENCODER_CPR");
    let baud = match env::var("OMNIADRC_LINK_BAUD") {
        Ok(text) => match text.trim().parse::<u32>() {
            Ok(b) if (1_200..=2_625_000).contains(&b) => b,
            _ => fail(&format!(
                "OMNIADRC_LINK_BAUD={text:?}: expected an integer baud rate in 1200..=2625000"
            )),
        },
        Err(_) => DEFAULT_BAUD,
    };
    let pins = match env::var("OMNIADRC_LINK_PINS").as_deref() {
        Ok("usart2-pa2-pa3") | Err(_) => "Usart2Pa2Pa3",
        Ok("usart3-pd8-pd9") => "Usart3Pd8Pd9",
        Ok(other) => fail(&format!(
            "OMNIADRC_LINK_PINS={other:?}: expected usart2-pa2-pa3 or usart3-pd8-pd9"
        )),
    };
    let cpr = match env::var("OMNIADRC_ENCODER_CPR") {
        Ok(text) => match text.trim().parse::<u32>() {
            Ok(c) if (4..=1_000_000).contains(&c) => c,
            _ => fail(&format!(
                "OMNIADRC_ENCODER_CPR={text:?}: expected an integer in 4..=1000000"
            )),
        },
        Err(_) => DEFAULT_ENCODER_CPR,
    };
    let config = format!(
        "/// Baud rate of the link UART on the real board (`OMNIADRC_LINK_BAUD`, default {DEFAULT_BAUD}).\n\
         pub const LINK_BAUD: u32 = {baud};\n\
         /// USART and pins of the link on the real board (`OMNIADRC_LINK_PINS`).\n\
         pub const LINK_PINS: LinkPins = LinkPins::{pins};\n\
         /// Encoder counts per wheel revolution (`OMNIADRC_ENCODER_CPR`, default {DEFAULT_ENCODER_CPR}).\n\
         pub const ENCODER_COUNTS_PER_REV: u32 = {cpr};\n"
    );
    fs::write(out.join("build_config.rs"), config).expect("write build_config.rs");
}

fn fail(message: &str) -> ! {
    eprintln!("error: {message}");
    std::process::exit(1);
}
