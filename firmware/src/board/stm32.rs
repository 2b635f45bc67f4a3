//! Peripheral drivers shared by both boards (the same silicon family: STM32F407 on the
//! Discovery, STM32F405 in QEMU's netduinoplus2): GPIO pin set-up, the interrupt-driven link
//! USART, the SysTick time base, the independent watchdog, the NVIC and the MPU stack guard, on
//! the `stm32f4` PAC (peripherals) and `cortex-m` (core peripherals). Each board uses part of
//! it (the emulator has no GPIO, for instance).
#![allow(dead_code)]

use core::sync::atomic::{AtomicU32, Ordering};

use stm32f4::stm32f407::usart1::RegisterBlock as Usart;
use stm32f4::stm32f407::Interrupt;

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

// ---------------------------------------------------------------- peripherals

/// The peripheral register blocks of the STM32F407 (the `stm32f4` PAC), as `'static`
/// references. Each access is a volatile read or write of one device register; the board code
/// is the only user and shares no register with another context except as noted at the use.
pub mod periph {
    use stm32f4::stm32f407 as pac;

    macro_rules! blocks {
        ($($(#[$doc:meta])* $name:ident: $ty:ty = $periph:ident;)*) => {$(
            $(#[$doc])*
            #[inline(always)]
            pub fn $name() -> &'static $ty {
                // SAFETY: the PAC's address of the register block of a peripheral of the
                // STM32F405/407, always mapped; register accesses through it are volatile.
                unsafe { &*pac::$periph::PTR }
            }
        )*};
    }
    blocks! {
        /// Reset and clock control (RM0090 §7.3).
        rcc: pac::rcc::RegisterBlock = RCC;
        /// Embedded flash interface (RM0090 §3.9).
        flash: pac::flash::RegisterBlock = FLASH;
        /// GPIO port A.
        gpioa: pac::gpioa::RegisterBlock = GPIOA;
        /// GPIO port B.
        gpiob: pac::gpiob::RegisterBlock = GPIOB;
        /// GPIO port C.
        gpioc: pac::gpioi::RegisterBlock = GPIOC;
        /// GPIO port D.
        gpiod: pac::gpioi::RegisterBlock = GPIOD;
        /// GPIO port E.
        gpioe: pac::gpioi::RegisterBlock = GPIOE;
        /// TIM1 (advanced-control, APB2, timer clock 168 MHz). Not modelled by QEMU.
        tim1: pac::tim1::RegisterBlock = TIM1;
        /// TIM8 (advanced-control, APB2, timer clock 168 MHz). Not modelled by QEMU.
        tim8: pac::tim1::RegisterBlock = TIM8;
        /// TIM2 (32-bit, APB1, timer clock 84 MHz).
        tim2: pac::tim2::RegisterBlock = TIM2;
        /// TIM3 (16-bit, APB1, timer clock 84 MHz).
        tim3: pac::tim3::RegisterBlock = TIM3;
        /// Independent watchdog (RM0090 §21.4), clocked by the ~32 kHz LSI.
        iwdg: pac::iwdg::RegisterBlock = IWDG;
        /// True random number generator (RM0090 §24; clocked by PLL48CLK).
        rng: pac::rng::RegisterBlock = RNG;
    }
}

// ---------------------------------------------------------------- GPIO

/// A GPIO port of the STM32F4 (ports C, D and E share one register-block type in the PAC).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Port {
    /// GPIOA.
    A,
    /// GPIOB.
    B,
    /// GPIOC.
    C,
    /// GPIOD.
    D,
    /// GPIOE.
    E,
}

/// Pin modes of GPIOx_MODER.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PinMode {
    /// Push-pull output.
    Output,
    /// Alternate function `n` (0–15, GPIOx_AFRL/AFRH).
    Alternate(u8),
}

/// The body of `configure_pin` for one port's register block (the PAC gives ports A, B and
/// C–K distinct types with the same register names): AFR, then OSPEEDR, PUPDR, MODER, each a
/// read-modify-write of the pin's field.
macro_rules! configure_port_pin {
    ($gpio:expr, $pin:expr, $mode:expr, $pull_up:expr) => {{
        let gpio = $gpio;
        let (pin, alternate) = ($pin, matches!($mode, PinMode::Alternate(_)));
        if let PinMode::Alternate(af) = $mode {
            if pin < 8 {
                gpio.afrl().modify(|_, w| w.afr(pin).set(af & 0xF));
            } else {
                gpio.afrh().modify(|_, w| w.afr(pin - 8).set(af & 0xF));
            }
        }
        gpio.ospeedr().modify(|_, w| {
            if alternate {
                w.ospeedr(pin).very_high_speed()
            } else {
                w.ospeedr(pin).medium_speed()
            }
        });
        gpio.pupdr().modify(|_, w| {
            if $pull_up {
                w.pupdr(pin).pull_up()
            } else {
                w.pupdr(pin).floating()
            }
        });
        gpio.moder().modify(|_, w| {
            if alternate {
                w.moder(pin).alternate()
            } else {
                w.moder(pin).output()
            }
        });
    }};
}

/// Configures pin `pin` (0–15) of `port`: mode, very high speed for alternate functions
/// (medium for outputs), optional pull-up (for UART RX and encoder inputs).
pub fn configure_pin(port: Port, pin: u8, mode: PinMode, pull_up: bool) {
    match port {
        Port::A => configure_port_pin!(periph::gpioa(), pin, mode, pull_up),
        Port::B => configure_port_pin!(periph::gpiob(), pin, mode, pull_up),
        Port::C | Port::D | Port::E => {
            let gpio = match port {
                Port::C => periph::gpioc(),
                Port::D => periph::gpiod(),
                _ => periph::gpioe(),
            };
            configure_port_pin!(gpio, pin, mode, pull_up)
        }
    }
}

/// Drives output pin `pin` (0–15) of port `gpio` (C–E) high or low (GPIOx_BSRR, atomic).
#[inline]
pub fn write_pin(gpio: &stm32f4::stm32f407::gpioi::RegisterBlock, pin: u8, high: bool) {
    gpio.bsrr().write(|w| {
        if high {
            w.bs(pin).set_bit()
        } else {
            w.br(pin).set_bit()
        }
    });
}

// ---------------------------------------------------------------- NVIC and reset

/// Enables interrupt `irq` in the NVIC with priority `priority` (0 = highest, 0–15: the
/// STM32F4 implements the upper 4 bits of each priority byte).
pub fn nvic_enable(irq: stm32f4::stm32f407::Interrupt, priority: u8) {
    // SAFETY: the board code is the only user of the NVIC, at start-up, before `irq` is
    // unmasked; changing a priority then breaks no priority-based critical section.
    unsafe {
        let mut core = cortex_m::Peripherals::steal();
        core.NVIC.set_priority(irq, (priority & 0xF) << 4);
        cortex_m::peripheral::NVIC::unmask(irq);
    }
}

/// Requests a system reset (AIRCR.SYSRESETREQ, cortex-m's `SCB::sys_reset`).
pub fn system_reset() -> ! {
    cortex_m::peripheral::SCB::sys_reset()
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
/// Address of the link USART's register block, set once by `link_init` before its interrupt
/// is enabled (0 before).
static LINK_BASE: AtomicU32 = AtomicU32::new(0);
static RX_OVERRUNS: AtomicU32 = AtomicU32::new(0);
static RX_FRAMING: AtomicU32 = AtomicU32::new(0);
static RX_DROPPED: AtomicU32 = AtomicU32::new(0);
static TX_DROPPED: AtomicU32 = AtomicU32::new(0);

/// The link USART, once `link_init` has run.
#[inline(always)]
fn link_usart() -> Option<&'static Usart> {
    let base = LINK_BASE.load(Ordering::Acquire) as usize;
    // SAFETY: a non-zero `LINK_BASE` is the address of a USART register block of the PAC
    // (stored by `link_init`), always mapped; register accesses through it are volatile.
    (base != 0).then(|| unsafe { &*(base as *const Usart) })
}

/// Sets up the USART at `usart` (a PAC register block pointer, e.g.
/// `stm32f407::USART2::PTR`) for the link: 8N1, `brr` (USART_BRR value for the baud rate at
/// the USART's bus clock: mantissa [15:4], fraction [3:0]), receiver interrupt into the ring,
/// and enables `irq` in the NVIC. The USART's bus clock and its pins must already be enabled
/// and configured.
pub fn link_init(usart: *const Usart, brr: u32, irq: Interrupt) {
    LINK_BASE.store(usart as u32, Ordering::Release);
    let Some(usart) = link_usart() else {
        return;
    };
    usart.cr1().reset();
    usart.brr().write(|w| {
        w.div_mantissa()
            .set(((brr >> 4) & 0xFFF) as u16)
            .div_fraction()
            .set((brr & 0xF) as u8)
    });
    usart.cr1().write(|w| {
        w.ue()
            .enabled()
            .te()
            .enabled()
            .re()
            .enabled()
            .rxneie()
            .enabled()
    });
    // Priority 1: above SysTick's default (lowest); nothing else is time-critical.
    nvic_enable(irq, 1);
}

/// The USART interrupt of the link: moves received bytes into the receive ring, counts
/// errors, and feeds the transmitter from the transmit ring while TXEIE is set.
pub fn link_irq() {
    let Some(usart) = link_usart() else {
        return;
    };
    let sr = usart.sr().read();
    if sr.rxne().bit_is_set() || sr.ore().bit_is_set() {
        // Reading SR then DR clears RXNE, ORE, FE and NF (RM0090 §30.6.1).
        let byte = usart.dr().read().bits() as u8;
        if sr.ore().bit_is_set() {
            RX_OVERRUNS.fetch_add(1, Ordering::Relaxed);
        }
        if sr.fe().bit_is_set() || sr.nf().bit_is_set() {
            // The byte is unreliable: drop it; the frame's CRC would reject it anyway.
            RX_FRAMING.fetch_add(1, Ordering::Relaxed);
        } else if !LINK_RX.push(byte) {
            RX_DROPPED.fetch_add(1, Ordering::Relaxed);
        }
    }
    if sr.txe().bit_is_set() && usart.cr1().read().txeie().bit_is_set() {
        match LINK_TX.pop() {
            Some(byte) => {
                usart.dr().write(|w| w.dr().set(u16::from(byte)));
            }
            None => {
                usart.cr1().modify(|_, w| w.txeie().disabled());
            }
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
    let usart = match link_usart() {
        Some(usart) if bytes.len() <= LINK_TX.free() => usart,
        _ => {
            TX_DROPPED.fetch_add(1, Ordering::Relaxed);
            return 0;
        }
    };
    for &b in bytes {
        // Cannot fail: the main loop is the only producer and checked the free space.
        let _ = LINK_TX.push(b);
    }
    // Start the transmitter from here, then let the TXE interrupt continue. With interrupts
    // masked the main loop is, for this moment, the ring's only consumer. On the real USART
    // the loop stops after one or two bytes (TXE clears while DR is full); QEMU 7.2 sends
    // synchronously, keeps TXE set and raises no TXE interrupt, so there it drains the ring.
    cortex_m::interrupt::free(|_| {
        while usart.sr().read().txe().bit_is_set() {
            match LINK_TX.pop() {
                Some(byte) => {
                    usart.dr().write(|w| w.dr().set(u16::from(byte)));
                }
                None => break,
            }
        }
        // The interrupt handler clears TXEIE only when it finds the ring empty.
        if LINK_TX.pending() > 0 {
            usart.cr1().modify(|_, w| w.txeie().enabled());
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
    use cortex_m::peripheral::syst::SystClkSource;
    // SAFETY: the board code is SysTick's only user; this runs once, at start-up.
    let mut syst = unsafe { cortex_m::Peripherals::steal() }.SYST;
    syst.disable_counter();
    syst.disable_interrupt();
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(SYSTICK_RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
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
        let value = cortex_m::peripheral::SYST::get_current();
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
pub fn iwdg_start(prescaler: u8, reload: u16) {
    let iwdg = periph::iwdg();
    iwdg.kr().write(|w| w.key().start());
    iwdg.kr().write(|w| w.key().unlock());
    iwdg.pr().write(|w| w.pr().set(prescaler & 0b111));
    iwdg.rlr().write(|w| w.rl().set(reload & 0xFFF));
    iwdg.kr().write(|w| w.key().feed());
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
    // SAFETY: the board code is the MPU's only user; this runs once, at start-up, and makes
    // inaccessible only the 32 bytes below the stack that no Rust object occupies.
    unsafe {
        let mpu = cortex_m::Peripherals::steal().MPU;
        // Region 0 (MPU_RNR); MPU_RBAR: the base; MPU_RASR: XN (bit 28), AP = 000 (no
        // access), SIZE = log2(32) - 1 = 4 (bits 5:1), ENABLE.
        mpu.rnr.write(0);
        mpu.rbar.write(base as u32);
        mpu.rasr.write((1 << 28) | (4 << 1) | 1);
        // MPU_CTRL: PRIVDEFENA (the default map elsewhere), ENABLE (ARMv7-M ARM §B3.5).
        mpu.ctrl.write((1 << 2) | 1);
    }
    cortex_m::asm::dsb();
    cortex_m::asm::isb();
    base
}

/// Reloads the independent watchdog counter.
#[inline]
pub fn iwdg_refresh() {
    periph::iwdg().kr().write(|w| w.key().feed());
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
