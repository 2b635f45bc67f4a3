//! The STM32F4 Discovery (STM32F407VG, 8 MHz crystal).
//!
//! Pin map (free pins of the Discovery: none of these is wired to an on-board part except as
//! noted; see firmware/README.md for the wiring):
//!
//! | function | pins | peripheral |
//! |---|---|---|
//! | link UART (default) | PA2 TX, PA3 RX | USART2, AF7 |
//! | link UART (`OMNIADRC_LINK_PINS=usart3-pd8-pd9`) | PD8 TX, PD9 RX | USART3, AF7 |
//! | wheel 1 PWM / DIR | PE9 / PE10 | TIM1 CH1, AF1 |
//! | wheel 2 PWM / DIR | PE11 / PE12 | TIM1 CH2, AF1 |
//! | wheel 3 PWM / DIR | PE13 / PE14 | TIM1 CH3, AF1 |
//! | motor drivers enable | PE15 (high = enabled) | GPIO |
//! | wheel 1 encoder A / B | PA15 / PB3 (JTDI / JTDO-SWO: SWD still works) | TIM2 CH1/CH2, AF1 |
//! | wheel 2 encoder A / B | PB4 / PB5 (PB4 = NJTRST) | TIM3 CH1/CH2, AF2 |
//! | wheel 3 encoder A / B | PC6 / PC7 (PC7 also reaches the audio DAC's MCLK input pin) | TIM8 CH1/CH2, AF3 |
//! | LEDs | PD12 green, PD13 orange, PD14 red, PD15 blue | GPIO |

use stm32f4::stm32f407 as pac;
use stm32f4::stm32f407::Interrupt;

use super::build_config::{LINK_BAUD, LINK_PINS};
use super::stm32::periph::{flash, gpiod, gpioe, rcc, rng, tim1, tim2, tim3, tim8};
use super::stm32::{self, configure_pin, write_pin, PinMode, Port};
use super::{
    clamp_duty, Board, BoardFault, BoardIo, Fatal, Leds, LinkPins, MotorDriver, Motors, SafetyClock,
};

/// APB1 clock after `setup_clocks` (USART2/3): HCLK / 4.
const APB1_HZ: u32 = 42_000_000;
/// The chip's clock when the crystal or the PLL fails: the 16 MHz HSI.
const HSI_HZ: u32 = 16_000_000;
/// TIM1 PWM period in timer clocks: 168 MHz / 8400 = 20 kHz (above hearing).
const PWM_PERIOD: u32 = 8_400;
/// Polls of a ready flag before the clock set-up gives up (≫ the crystal's 2 ms start-up
/// at 16 MHz).
const CLOCK_READY_POLLS: u32 = 500_000;

/// Direction pins (port E) per wheel (its encoder timers: TIM2, TIM3, TIM8).
const DIR_PINS: [u8; 3] = [10, 12, 14];
/// Driver enable pin (port E).
const ENABLE_PIN: u8 = 15;

/// The real board.
pub struct Discovery {
    fault: Option<BoardFault>,
    watchdog_reset: bool,
    motors: PwmMotors,
}

impl Discovery {
    /// Interrupt of the link USART (USART2 = 38, USART3 = 39; RM0090 Table 61).
    pub(super) const LINK_IRQ: Interrupt = match LINK_PINS {
        LinkPins::Usart2Pa2Pa3 => Interrupt::USART2,
        LinkPins::Usart3Pd8Pd9 => Interrupt::USART3,
    };

    /// Motors off, red LED, and a reset by the watchdog.
    pub(super) fn fatal(_what: Fatal<'_>) -> ! {
        PwmMotors::emergency_stop();
        write_leds(Leds {
            fault: true,
            ..Leds::default()
        });
        // Starting an already running IWDG is harmless; it resets the chip in ≤ 0.6 s.
        stm32::iwdg_start(1, 1_000);
        loop {
            cortex_m::asm::nop();
        }
    }
}

/// 8 MHz HSE → PLL (M = 8, N = 336, P = 2, Q = 7) → SYSCLK 168 MHz, AHB 168 MHz, APB1 42 MHz,
/// APB2 84 MHz, USB 48 MHz (RM0090 §6.3.2 RCC_PLLCFGR, §6.3.3 RCC_CFGR), five flash wait
/// states with prefetch and caches (§3.5.1). Voltage scale 1 is the reset value of PWR_CR.VOS
/// on the STM32F407.
fn setup_clocks() -> Result<(), BoardFault> {
    let wait = |ready: &dyn Fn() -> bool| {
        for _ in 0..CLOCK_READY_POLLS {
            if ready() {
                return Ok(());
            }
        }
        Err(BoardFault::ClockSetup)
    };
    let (flash, rcc) = (flash(), rcc());
    // FLASH_ACR = LATENCY 5 (150 < HCLK <= 168 MHz at 2.7-3.6 V, RM0090 Table 10) | PRFTEN |
    // ICEN | DCEN.
    flash.acr().write(|w| {
        w.latency()
            .ws5()
            .prften()
            .enabled()
            .icen()
            .enabled()
            .dcen()
            .enabled()
    });
    wait(&|| flash.acr().read().latency().is_ws5())?;
    rcc.cr().modify(|_, w| w.hseon().on());
    wait(&|| rcc.cr().read().hserdy().is_ready())?;
    // The reserved bits of RCC_PLLCFGR keep their value.
    rcc.pllcfgr().modify(|_, w| {
        // SAFETY: codes inside the fields' valid ranges (RM0090 §7.3.2): VCO input 8 MHz / 8
        // = 1 MHz, VCO 336 MHz, SYSCLK 336 / 2 = 168 MHz, the 48 MHz clock 336 / 7.
        unsafe { w.pllm().bits(8).plln().bits(336).pllq().bits(7) }
            .pllp()
            .div2()
            .pllsrc()
            .hse()
    });
    rcc.cfgr()
        .modify(|_, w| w.hpre().div1().ppre1().div4().ppre2().div2());
    rcc.cr().modify(|_, w| w.pllon().on());
    wait(&|| rcc.cr().read().pllrdy().is_ready())?;
    rcc.cfgr().modify(|_, w| w.sw().pll());
    wait(&|| rcc.cfgr().read().sws().is_pll())
}

fn write_leds(leds: Leds) {
    let port = gpiod();
    write_pin(port, 12, leds.link_ok);
    write_pin(port, 13, leds.armed);
    write_pin(port, 14, leds.fault);
    write_pin(port, 15, leds.heartbeat);
}

super::stm32_clock_link_and_watchdog!(Discovery, SafetyClock::BoardTimer);

impl Discovery {
    /// `step_cost` from SysTick ticks: SysTick runs on the CPU clock, so ticks are cycles.
    fn step_cost_of(ticks: u64) -> u32 {
        ticks.min(u64::from(u32::MAX)) as u32
    }
}

impl BoardIo for Discovery {
    const EMULATED: bool = false;

    fn fault(&self) -> Option<BoardFault> {
        self.fault
    }

    fn reset_by_watchdog(&self) -> bool {
        self.watchdog_reset
    }

    fn boot_nonce(&mut self) -> u64 {
        hardware_random_u64().unwrap_or_else(|| {
            // No RNG clock (the clock set-up failed): the device ID and the time since reset
            // still tell this boot from the last one most of the time.
            let id = unique_device_id().map(u64::from);
            (id[0] << 32 | id[1]) ^ id[2].rotate_left(17) ^ stm32::ticks()
        })
    }
    fn link_key(&self) -> omniadrc_core::protocol::LinkKey {
        omniadrc_core::protocol::LinkKey::from_sector(&super::stm32::key_sector())
    }
}

/// 64 bits from the true random generator (RM0090 §24.3), or `None` when it reports a seed or
/// clock error or gives nothing within a bounded wait.
fn hardware_random_u64() -> Option<u64> {
    rcc().ahb2enr().modify(|_, w| w.rngen().enabled());
    cortex_m::asm::dsb();
    let rng = rng();
    rng.cr().modify(|_, w| w.rngen().set_bit());
    let word = || {
        for _ in 0..100_000 {
            let sr = rng.sr().read();
            if sr.cecs().bit_is_set() || sr.secs().bit_is_set() {
                return None;
            }
            if sr.drdy().bit_is_set() {
                return Some(rng.dr().read().bits());
            }
        }
        None
    };
    let high = word()?;
    let low = word()?;
    Some(u64::from(high) << 32 | u64::from(low))
}

impl Motors for Discovery {
    type Driver = PwmMotors;
    const ENCODER_COUNTS_PER_REV: u32 = super::build_config::ENCODER_COUNTS_PER_REV;

    fn motors(&mut self) -> &mut PwmMotors {
        &mut self.motors
    }

    fn encoder_counts(&mut self) -> Option<[u16; 3]> {
        Some([
            tim2().cnt().read().bits() as u16,
            tim3().cnt().read().bits() as u16,
            tim8().cnt().read().bits() as u16,
        ])
    }
}

impl Board for Discovery {
    const NAME: &'static str = "stm32f4-discovery";

    fn init() -> Self {
        super::claim_board();
        // Motors off before anything else (the clock set-up below may wait for the crystal):
        // GPIOE clocked, the drivers' enable and the PWM pins driven low. Until here the
        // external pull-downs hold them (see the wiring notes in firmware/README.md).
        let rcc = rcc();
        rcc.ahb1enr().modify(|_, w| w.gpioeen().enabled());
        cortex_m::asm::dsb();
        for pin in [ENABLE_PIN, 9, 11, 13] {
            write_pin(gpioe(), pin, false);
            configure_pin(Port::E, pin, PinMode::Output, false);
        }
        stm32::stack_guard_init();
        // RCC_CSR.IWDGRSTF (bit 29; `wdgrstf` in the PAC), then RMVF (bit 24) clears the reset
        // flags (RM0090 §7.3.21).
        let watchdog_reset = rcc.csr().read().wdgrstf().bit_is_set();
        rcc.csr().modify(|_, w| w.rmvf().set_bit());
        let fault = setup_clocks().err();
        let usart_clock = if fault.is_some() { HSI_HZ } else { APB1_HZ };

        // GPIOA..GPIOE clocks; TIM2, TIM3, USART2, USART3; TIM1, TIM8.
        rcc.ahb1enr().modify(|_, w| {
            w.gpioaen().enabled();
            w.gpioben().enabled();
            w.gpiocen().enabled();
            w.gpioden().enabled();
            w.gpioeen().enabled()
        });
        rcc.apb1enr().modify(|_, w| {
            w.tim2en().enabled();
            w.tim3en().enabled();
            w.usart2en().enabled();
            w.usart3en().enabled()
        });
        rcc.apb2enr()
            .modify(|_, w| w.tim1en().enabled().tim8en().enabled());
        cortex_m::asm::dsb();

        for pin in 12..=15 {
            configure_pin(Port::D, pin, PinMode::Output, false);
        }
        write_leds(Leds {
            fault: fault.is_some(),
            ..Leds::default()
        });

        let (usart, tx, rx) = match LINK_PINS {
            LinkPins::Usart2Pa2Pa3 => (pac::USART2::PTR, (Port::A, 2), (Port::A, 3)),
            LinkPins::Usart3Pd8Pd9 => (pac::USART3::PTR, (Port::D, 8), (Port::D, 9)),
        };
        configure_pin(tx.0, tx.1, PinMode::Alternate(7), false);
        configure_pin(rx.0, rx.1, PinMode::Alternate(7), true);

        let motors = PwmMotors::init();
        init_encoders();

        stm32::systick_init();
        stm32::link_init(
            usart,
            stm32::usart_brr(usart_clock, LINK_BAUD),
            Self::LINK_IRQ,
        );
        Discovery {
            fault,
            watchdog_reset,
            motors,
        }
    }

    super::stm32_main_loop_io!();

    fn set_leds(&mut self, leds: Leds) {
        write_leds(leds);
    }

    fn start_watchdog(&mut self) {
        stm32::iwdg_start(super::WATCHDOG_PRESCALER, super::WATCHDOG_RELOAD);
    }

    fn console(&mut self, _text: &str) {}

    fn exit(_code: u32) -> ! {
        PwmMotors::emergency_stop();
        stm32::system_reset()
    }
}

/// Quadrature encoder mode 3 (count on both edges of both inputs, RM0090 §18.3.16) on TIM2,
/// TIM3 and TIM8, 16-bit wrap, input filter fCK_INT/1 N = 8.
fn init_encoders() {
    let pins = [
        (Port::A, 15, 1),
        (Port::B, 3, 1),
        (Port::B, 4, 2),
        (Port::B, 5, 2),
        (Port::C, 6, 3),
        (Port::C, 7, 3),
    ];
    for (port, pin, af) in pins {
        configure_pin(port, pin, PinMode::Alternate(af), true);
    }
    // The same sequence on each timer (three register-block types in the PAC: TIM2 is 32-bit,
    // TIM3 16-bit, TIM8 advanced-control).
    macro_rules! encoder_mode_3 {
        ($t:expr) => {{
            let t = $t;
            t.cr1().reset();
            // CC1S = 01 (IC1 on TI1), IC1F = 0011; CC2S = 01 (IC2 on TI2), IC2F = 0011.
            t.ccmr1_input().write(|w| {
                w.cc1s().ti1();
                w.ic1f().fck_int_n8();
                w.cc2s().ti2();
                w.ic2f().fck_int_n8()
            });
            t.ccer().reset();
            t.smcr().write(|w| w.sms().encoder_mode_3());
            t.psc().write(|w| w.psc().set(0));
            t.arr().write(|w| w.arr().set(0xFFFF));
            t.egr().write(|w| w.ug().set_bit());
            t.cr1().write(|w| w.cen().enabled());
        }};
    }
    encoder_mode_3!(tim2());
    encoder_mode_3!(tim3());
    encoder_mode_3!(tim8());
}

/// Three PWM + direction H-bridge channels on TIM1 (edge-aligned PWM mode 1 at 20 kHz) and a
/// common driver enable (PE15).
pub struct PwmMotors {
    enabled: bool,
    duties: [f32; 3],
}

impl PwmMotors {
    fn init() -> Self {
        for pin in DIR_PINS.into_iter().chain([ENABLE_PIN]) {
            write_pin(gpioe(), pin, false);
            configure_pin(Port::E, pin, PinMode::Output, false);
        }
        for pin in [9, 11, 13] {
            configure_pin(Port::E, pin, PinMode::Alternate(1), false);
        }
        let t = tim1();
        t.cr1().reset();
        t.psc().write(|w| w.psc().set(0));
        t.arr().write(|w| w.arr().set((PWM_PERIOD - 1) as u16));
        for ch in 0..3 {
            t.ccr(ch).write(|w| w.ccr().set(0));
        }
        // OCxM = 110 (PWM mode 1) with preload (OCxPE) on channels 1, 2 (CCMR1) and 3 (CCMR2).
        t.ccmr1_output().write(|w| {
            w.oc1m().pwm_mode1();
            w.oc1pe().enabled();
            w.oc2m().pwm_mode1();
            w.oc2pe().enabled()
        });
        t.ccmr2_output()
            .write(|w| w.oc3m().pwm_mode1().oc3pe().enabled());
        t.ccer()
            .write(|w| w.cc1e().set_bit().cc2e().set_bit().cc3e().set_bit());
        t.egr().write(|w| w.ug().set_bit());
        t.bdtr().write(|w| w.moe().set_bit());
        t.cr1().write(|w| w.arpe().enabled().cen().enabled());
        PwmMotors {
            enabled: false,
            duties: [0.0; 3],
        }
    }

    /// Zero duty and drivers disabled, from any context (fault handlers).
    fn emergency_stop() {
        write_pin(gpioe(), ENABLE_PIN, false);
        for ch in 0..3 {
            tim1().ccr(ch).write(|w| w.ccr().set(0));
        }
    }

    fn apply(&mut self) {
        for (wheel, &duty) in self.duties.iter().enumerate() {
            write_pin(gpioe(), DIR_PINS[wheel], duty < 0.0);
            let compare = libm::roundf(libm::fabsf(duty) * PWM_PERIOD as f32) as u32;
            tim1()
                .ccr(wheel)
                .write(|w| w.ccr().set(compare.min(PWM_PERIOD) as u16));
        }
    }
}

impl MotorDriver for PwmMotors {
    fn set_enabled(&mut self, enabled: bool) {
        if !enabled {
            self.duties = [0.0; 3];
            self.apply();
        }
        self.enabled = enabled;
        write_pin(gpioe(), ENABLE_PIN, enabled);
    }

    fn is_enabled(&self) -> bool {
        self.enabled
    }

    fn set_duties(&mut self, duties: [f32; 3]) {
        self.duties = if self.enabled {
            duties.map(clamp_duty)
        } else {
            [0.0; 3]
        };
        self.apply();
    }

    fn duties(&self) -> [f32; 3] {
        self.duties
    }
}

/// The 96-bit unique device ID (RM0090 §39.1, at 0x1FFF_7A10; not a peripheral of the PAC).
fn unique_device_id() -> [u32; 3] {
    const UID: usize = 0x1FFF_7A10;
    // SAFETY: the system memory holding the ID is always mapped and read-only; reading it has
    // no side effect.
    [0, 4, 8].map(|offset| unsafe { core::ptr::read_volatile((UID + offset) as *const u32) })
}
