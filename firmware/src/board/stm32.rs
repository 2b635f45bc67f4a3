//! Peripheral drivers shared by both boards (the same silicon family: STM32F407 on the
//! Discovery, STM32F405 in QEMU's netduinoplus2): GPIO pin set-up, the interrupt-driven link
//! USART, the SysTick time base, the independent watchdog and the NVIC. Each board uses part of
//! it (the emulator has no GPIO, for instance).
#![allow(dead_code)]

use core::sync::atomic::{AtomicU32, Ordering};

use super::regs::{gpio, iwdg, scs, usart};
use super::ring::ByteRing;
use super::LinkErrors;

// ---------------------------------------------------------------- link key

/// Address of the link key: the first 32 bytes of flash sector 11, the last 128 KiB sector of
/// the STM32F407VG (and of QEMU's STM32F405RG; RM0090 §3.3, Table 5), which `memory.x` keeps
/// out of the image. Written through the debug probe (`firmware/README.md`, "The link key");
/// on the emulator by QEMU's `-device loader` (`omniadrc emulate --key`).
pub const KEY_SECTOR_ADDRESS: usize = 0x080E_0000;

/// The 32 bytes at [`KEY_SECTOR_ADDRESS`] (all 0xFF when the sector is erased), read once at
/// start-up and given to the supervisor as a `LinkKey`.
pub fn key_sector() -> [u8; 32] {
    let mut key = [0u8; 32];
    for (i, b) in key.iter_mut().enumerate() {
        // SAFETY: the flash is always mapped and readable at this address (inside the 1 MiB
        // of both chips); a read of it has no side effect.
        *b = unsafe { core::ptr::read_volatile((KEY_SECTOR_ADDRESS + i) as *const u8) };
    }
    key
}

// ---------------------------------------------------------------- GPIO

/// Pin modes of GPIOx_MODER.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PinMode {
    /// Push-pull output.
    Output,
    /// Alternate function `n` (0–15, GPIOx_AFRL/AFRH).
    Alternate(u32),
}

/// Configures pin `pin` (0–15) of `port`: mode, very high speed for alternate functions,
/// optional pull-up (for UART RX and encoder inputs).
pub fn configure_pin(port: usize, pin: u32, mode: PinMode, pull_up: bool) {
    let shift = 2 * pin;
    let (moder, speed) = match mode {
        PinMode::Output => (0b01, 0b01),
        PinMode::Alternate(af) => {
            let shift_af = 4 * (pin % 8);
            gpio::afr(port, pin).modify(|v| (v & !(0xF << shift_af)) | ((af & 0xF) << shift_af));
            (0b10, 0b11)
        }
    };
    gpio::ospeedr(port).modify(|v| (v & !(0b11 << shift)) | (speed << shift));
    gpio::pupdr(port).modify(|v| (v & !(0b11 << shift)) | (u32::from(pull_up) << shift));
    gpio::moder(port).modify(|v| (v & !(0b11 << shift)) | (moder << shift));
}

/// Drives output pin `pin` of `port` high or low (GPIOx_BSRR, atomic).
#[inline]
pub fn write_pin(port: usize, pin: u32, high: bool) {
    gpio::bsrr(port).write(if high { 1 << pin } else { 1 << (pin + 16) });
}

// ---------------------------------------------------------------- NVIC and reset

/// Enables interrupt `irq` in the NVIC with priority `priority` (0 = highest, 0–15).
pub fn nvic_enable(irq: u32, priority: u8) {
    let shift = 8 * (irq % 4);
    scs::nvic_ipr_word(irq)
        .modify(|v| (v & !(0xFF << shift)) | (u32::from(priority & 0xF) << (shift + 4)));
    scs::nvic_iser(irq).write(1 << (irq % 32));
}

/// Requests a system reset (AIRCR.SYSRESETREQ).
pub fn system_reset() -> ! {
    cortex_m::asm::dsb();
    scs::AIRCR.write((0x05FA << 16) | (1 << 2));
    cortex_m::asm::dsb();
    loop {
        cortex_m::asm::nop();
    }
}

// ---------------------------------------------------------------- link USART

/// Bytes of each link ring: room for several of the largest frames
/// (`protocol::MAX_FRAME`, 138 bytes: a telemetry frame) in each direction.
const LINK_RING: usize = 1024;
const _: () = assert!(LINK_RING >= 4 * omniadrc_core::protocol::MAX_FRAME);
/// Receive ring of the link (filled by the USART interrupt).
static LINK_RX: ByteRing<LINK_RING> = ByteRing::new();
/// Transmit ring of the link (drained by the USART interrupt).
static LINK_TX: ByteRing<LINK_RING> = ByteRing::new();
/// Base address of the link USART, set once by `link_init` before its interrupt is enabled.
static LINK_BASE: AtomicU32 = AtomicU32::new(0);
static RX_OVERRUNS: AtomicU32 = AtomicU32::new(0);
static RX_FRAMING: AtomicU32 = AtomicU32::new(0);
static RX_DROPPED: AtomicU32 = AtomicU32::new(0);
static TX_DROPPED: AtomicU32 = AtomicU32::new(0);

/// Sets up USART `base` for the link: 8N1, `brr` (USART_BRR value for the baud rate at the
/// USART's bus clock), receiver interrupt into the ring, and enables `irq` in the NVIC.
/// The USART's bus clock and its pins must already be enabled and configured.
pub fn link_init(base: usize, brr: u32, irq: u32) {
    LINK_BASE.store(base as u32, Ordering::Release);
    usart::cr1(base).write(0);
    usart::brr(base).write(brr);
    usart::cr1(base).write(usart::CR1_UE | usart::CR1_TE | usart::CR1_RE | usart::CR1_RXNEIE);
    // Priority 1: above SysTick's default (lowest); nothing else is time-critical.
    nvic_enable(irq, 1);
}

/// The USART interrupt of the link: moves received bytes into the receive ring, counts
/// errors, and feeds the transmitter from the transmit ring while TXEIE is set.
pub fn link_irq() {
    let base = LINK_BASE.load(Ordering::Acquire) as usize;
    if base == 0 {
        return;
    }
    let sr = usart::sr(base).read();
    if sr & (usart::SR_RXNE | usart::SR_ORE) != 0 {
        // Reading SR then DR clears RXNE, ORE, FE and NF (RM0090 §30.6.1).
        let byte = usart::dr(base).read() as u8;
        if sr & usart::SR_ORE != 0 {
            RX_OVERRUNS.fetch_add(1, Ordering::Relaxed);
        }
        if sr & (usart::SR_FE | usart::SR_NF) != 0 {
            // The byte is unreliable: drop it; the frame's CRC would reject it anyway.
            RX_FRAMING.fetch_add(1, Ordering::Relaxed);
        } else if !LINK_RX.push(byte) {
            RX_DROPPED.fetch_add(1, Ordering::Relaxed);
        }
    }
    let cr1 = usart::cr1(base);
    if sr & usart::SR_TXE != 0 && cr1.read() & usart::CR1_TXEIE != 0 {
        match LINK_TX.pop() {
            Some(byte) => usart::dr(base).write(u32::from(byte)),
            None => cr1.clear_bits(usart::CR1_TXEIE),
        }
    }
}

/// Next received byte of the link, if any.
pub fn link_read() -> Option<u8> {
    LINK_RX.pop()
}

/// Queues `bytes` for transmission; returns how many were queued (all or none: a frame is
/// never cut in half; a frame that does not fit is dropped and counted).
pub fn link_write(bytes: &[u8]) -> usize {
    let base = LINK_BASE.load(Ordering::Acquire) as usize;
    if base == 0 || bytes.len() > LINK_TX.free() {
        TX_DROPPED.fetch_add(1, Ordering::Relaxed);
        return 0;
    }
    for &b in bytes {
        // Cannot fail: the main loop is the only producer and checked the free space.
        let _ = LINK_TX.push(b);
    }
    // Start the transmitter from here, then let the TXE interrupt continue. With interrupts
    // masked the main loop is, for this moment, the ring's only consumer. On the real USART
    // the loop stops after one or two bytes (TXE clears while DR is full); QEMU 7.2 sends
    // synchronously, keeps TXE set and raises no TXE interrupt, so there it drains the ring.
    cortex_m::interrupt::free(|_| {
        while usart::sr(base).read() & usart::SR_TXE != 0 {
            match LINK_TX.pop() {
                Some(byte) => usart::dr(base).write(u32::from(byte)),
                None => break,
            }
        }
        // The interrupt handler clears TXEIE only when it finds the ring empty.
        if LINK_TX.pending() > 0 {
            usart::cr1(base).set_bits(usart::CR1_TXEIE);
        }
    });
    bytes.len()
}

/// Bytes waiting in the transmit ring.
pub fn link_tx_pending() -> usize {
    LINK_TX.pending()
}

/// Error counters of the link since reset.
pub fn link_errors() -> LinkErrors {
    LinkErrors {
        rx_overruns: RX_OVERRUNS.load(Ordering::Relaxed),
        rx_framing: RX_FRAMING.load(Ordering::Relaxed),
        rx_dropped: RX_DROPPED.load(Ordering::Relaxed),
        tx_dropped: TX_DROPPED.load(Ordering::Relaxed),
    }
}

/// USART_BRR for `baud` at bus clock `pclk_hz` with 16× oversampling: USARTDIV · 16 rounded
/// (RM0090 §30.3.4, mantissa in [15:4], fraction in [3:0]).
pub const fn usart_brr(pclk_hz: u32, baud: u32) -> u32 {
    (pclk_hz + baud / 2) / baud
}

// ---------------------------------------------------------------- SysTick time base

/// SysTick input: the processor clock, 168 MHz on both boards (the Discovery after the PLL
/// set-up; QEMU's netduinoplus2 models SYSCLK at 168 MHz).
pub const SYSTICK_HZ: u32 = 168_000_000;
/// SysTick reload: one interrupt per millisecond.
const SYSTICK_RELOAD: u32 = SYSTICK_HZ / 1_000 - 1;
/// Milliseconds since `systick_init`.
static MILLIS: AtomicU32 = AtomicU32::new(0);

/// Starts SysTick on the processor clock with a 1 kHz interrupt (SYST_CSR = ENABLE | TICKINT |
/// CLKSOURCE).
pub fn systick_init() {
    scs::SYST_CSR.write(0);
    scs::SYST_RVR.write(SYSTICK_RELOAD);
    scs::SYST_CVR.write(0);
    scs::SYST_CSR.write(0b111);
}

/// The SysTick exception body.
pub fn systick_tick() {
    MILLIS.fetch_add(1, Ordering::Relaxed);
}

/// Processor-clock ticks since `systick_init` (the millisecond count is a `u32`: it wraps after
/// 49.7 days).
pub fn ticks() -> u64 {
    loop {
        let before = MILLIS.load(Ordering::Acquire);
        let value = scs::SYST_CVR.read();
        let after = MILLIS.load(Ordering::Acquire);
        if before == after {
            // A wrap between the CVR read and the interrupt (interrupts masked) shows as a
            // pending COUNTFLAG; without masked sections in this firmware it does not occur.
            return u64::from(before) * u64::from(SYSTICK_RELOAD + 1)
                + u64::from(SYSTICK_RELOAD - value.min(SYSTICK_RELOAD));
        }
    }
}

/// Microseconds since `systick_init`.
pub fn micros() -> u64 {
    ticks() / u64::from(SYSTICK_HZ / 1_000_000)
}

/// Milliseconds since `systick_init`.
pub fn millis() -> u32 {
    MILLIS.load(Ordering::Relaxed)
}

// ---------------------------------------------------------------- independent watchdog

/// Starts the independent watchdog with a timeout of `reload` × `4 · 2^prescaler` LSI periods
/// (LSI ≈ 32 kHz, 17–47 kHz over temperature and parts, RM0090 §21.3 and the datasheet).
pub fn iwdg_start(prescaler: u32, reload: u32) {
    iwdg::KR.write(iwdg::KEY_START);
    iwdg::KR.write(iwdg::KEY_UNLOCK);
    iwdg::PR.write(prescaler & 0b111);
    iwdg::RLR.write(reload & 0xFFF);
    iwdg::KR.write(iwdg::KEY_REFRESH);
}

/// Size of the stack guard region, bytes (the MPU's smallest region).
pub const STACK_GUARD_BYTES: usize = 32;

/// The address of the stack guard: the end of the static data, rounded up to the region size.
pub fn stack_guard_base() -> usize {
    extern "C" {
        static __euninit: u32;
    }
    let end = core::ptr::addr_of!(__euninit) as usize;
    (end + STACK_GUARD_BYTES - 1) & !(STACK_GUARD_BYTES - 1)
}

/// Makes the 32 bytes just above the static data (the bottom of the stack, which grows down
/// towards them) a no-access MPU region, with the default memory map for everything else. A
/// stack that overflows then faults at the guard instead of silently overwriting the static
/// state (the supervisor, the delay line); the fault handler stops the motors, or, when even
/// stacking the exception faults, the core locks up and the independent watchdog resets the
/// chip (pins floating, held off by the wiring's pull-downs). Returns the guard's address.
pub fn stack_guard_init() -> usize {
    let base = stack_guard_base();
    // SIZE = log2(32) - 1 = 4; AP = 000 (no access); XN.
    scs::MPU_RNR.write(0);
    scs::MPU_RBAR.write(base as u32);
    scs::MPU_RASR.write((1 << 28) | (4 << 1) | 1);
    // PRIVDEFENA: the default map elsewhere; ENABLE.
    scs::MPU_CTRL.write((1 << 2) | 1);
    cortex_m::asm::dsb();
    cortex_m::asm::isb();
    base
}

/// Reloads the independent watchdog counter.
#[inline]
pub fn iwdg_refresh() {
    iwdg::KR.write(iwdg::KEY_REFRESH);
}

/// Sleeps until the next interrupt (UART byte, SysTick), unless a received byte already
/// waits. Interrupts are masked between the check and WFI, so a byte that arrives in between
/// wakes WFI at once (a pending interrupt ends WFI even while PRIMASK masks it, ARMv7-M ARM
/// §B1.5.19) instead of waiting for the next SysTick; the handler runs when they are unmasked.
#[inline]
pub fn wait_for_interrupt() {
    cortex_m::interrupt::disable();
    if LINK_RX.pending() == 0 {
        cortex_m::asm::wfi();
    }
    // SAFETY: interrupts were enabled before this function (the main loop never runs masked).
    unsafe { cortex_m::interrupt::enable() };
}
