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

use super::build_config::{LINK_BAUD, LINK_PINS};
use super::regs::{flash, gpio, rcc, tim, usart};
use super::stm32::{self, configure_pin, write_pin, PinMode};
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

/// Encoder timers per wheel.
const ENCODER_TIMERS: [usize; 3] = [tim::TIM2, tim::TIM3, tim::TIM8];
/// Direction pins (port E) per wheel.
const DIR_PINS: [u32; 3] = [10, 12, 14];
/// Driver enable pin (port E).
const ENABLE_PIN: u32 = 15;

/// The real board.
pub struct Discovery {
    fault: Option<BoardFault>,
    watchdog_reset: bool,
    motors: PwmMotors,
}

impl Discovery {
    /// NVIC position of the link USART (USART2 = 38, USART3 = 39; RM0090 Table 61).
    pub(super) const LINK_IRQ: u32 = match LINK_PINS {
        LinkPins::Usart2Pa2Pa3 => 38,
        LinkPins::Usart3Pd8Pd9 => 39,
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
    let wait = |reg: super::regs::Reg, mask: u32, value: u32| {
        for _ in 0..CLOCK_READY_POLLS {
            if reg.read() & mask == value {
                return Ok(());
            }
        }
        Err(BoardFault::ClockSetup)
    };
    flash::ACR.write(flash::ACR_LATENCY_5WS | flash::ACR_PRFTEN_ICEN_DCEN);
    wait(flash::ACR, 0b111, flash::ACR_LATENCY_5WS)?;
    rcc::CR.set_bits(rcc::CR_HSEON);
    wait(rcc::CR, rcc::CR_HSERDY, rcc::CR_HSERDY)?;
    rcc::PLLCFGR.modify(|v| {
        // Keep the reserved bits; PLLM [5:0], PLLN [14:6], PLLP [17:16], PLLSRC 22, PLLQ [27:24].
        let fields = 0x3F | (0x1FF << 6) | (0b11 << 16) | (1 << 22) | (0xF << 24);
        (v & !fields) | 8 | (336 << 6) | rcc::PLLCFGR_PLLSRC_HSE | (7 << 24)
    });
    rcc::CFGR.modify(|v| {
        (v & !((0xF << 4) | (0b111 << 10) | (0b111 << 13)))
            | rcc::CFGR_PPRE1_DIV4
            | rcc::CFGR_PPRE2_DIV2
    });
    rcc::CR.set_bits(rcc::CR_PLLON);
    wait(rcc::CR, rcc::CR_PLLRDY, rcc::CR_PLLRDY)?;
    rcc::CFGR.modify(|v| (v & !0b11) | rcc::CFGR_SW_PLL);
    wait(rcc::CFGR, rcc::CFGR_SWS_MASK, rcc::CFGR_SWS_PLL)
}

fn write_leds(leds: Leds) {
    write_pin(gpio::D, 12, leds.link_ok);
    write_pin(gpio::D, 13, leds.armed);
    write_pin(gpio::D, 14, leds.fault);
    write_pin(gpio::D, 15, leds.heartbeat);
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
            let id = super::regs::uid::WORDS.map(|w| u64::from(w.read()));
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
    use super::regs::{rcc, rng};
    rcc::AHB2ENR.set_bits(1 << 6);
    cortex_m::asm::dsb();
    rng::CR.set_bits(1 << 2);
    let word = || {
        for _ in 0..100_000 {
            let sr = rng::SR.read();
            if sr & 0b110 != 0 {
                return None;
            }
            if sr & 1 != 0 {
                return Some(rng::DR.read());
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
        Some(ENCODER_TIMERS.map(|t| tim::cnt(t).read() as u16))
    }
}

impl Board for Discovery {
    const NAME: &'static str = "stm32f4-discovery";

    fn init() -> Self {
        super::claim_board();
        // Motors off before anything else (the clock set-up below may wait for the crystal):
        // GPIOE clocked, the drivers' enable and the PWM pins driven low. Until here the
        // external pull-downs hold them (see the wiring notes in firmware/README.md).
        rcc::AHB1ENR.set_bits(1 << 4);
        cortex_m::asm::dsb();
        for pin in [ENABLE_PIN, 9, 11, 13] {
            write_pin(gpio::E, pin, false);
            configure_pin(gpio::E, pin, PinMode::Output, false);
        }
        stm32::stack_guard_init();
        // RCC_CSR.IWDGRSTF (bit 29), then RMVF (bit 24) clears the reset flags (RM0090 §7.3.21).
        let watchdog_reset = rcc::CSR.read() & (1 << 29) != 0;
        rcc::CSR.set_bits(1 << 24);
        let fault = setup_clocks().err();
        let usart_clock = if fault.is_some() { HSI_HZ } else { APB1_HZ };

        // GPIOA..GPIOE clocks; TIM2, TIM3, USART2, USART3; TIM1, TIM8.
        rcc::AHB1ENR.set_bits(0b1_1111);
        rcc::APB1ENR.set_bits((1 << 0) | (1 << 1) | (1 << 17) | (1 << 18));
        rcc::APB2ENR.set_bits((1 << 0) | (1 << 1));
        cortex_m::asm::dsb();

        for pin in 12..=15 {
            configure_pin(gpio::D, pin, PinMode::Output, false);
        }
        write_leds(Leds {
            fault: fault.is_some(),
            ..Leds::default()
        });

        let (base, tx, rx) = match LINK_PINS {
            LinkPins::Usart2Pa2Pa3 => (usart::USART2, (gpio::A, 2), (gpio::A, 3)),
            LinkPins::Usart3Pd8Pd9 => (usart::USART3, (gpio::D, 8), (gpio::D, 9)),
        };
        configure_pin(tx.0, tx.1, PinMode::Alternate(7), false);
        configure_pin(rx.0, rx.1, PinMode::Alternate(7), true);

        let motors = PwmMotors::init();
        init_encoders();

        stm32::systick_init();
        stm32::link_init(
            base,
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
        (gpio::A, 15, 1),
        (gpio::B, 3, 1),
        (gpio::B, 4, 2),
        (gpio::B, 5, 2),
        (gpio::C, 6, 3),
        (gpio::C, 7, 3),
    ];
    for (port, pin, af) in pins {
        configure_pin(port, pin, PinMode::Alternate(af), true);
    }
    for t in ENCODER_TIMERS {
        tim::cr1(t).write(0);
        // CC1S = 01 (IC1 on TI1), IC1F = 0011; CC2S = 01 (IC2 on TI2), IC2F = 0011.
        tim::ccmr1(t).write(0b01 | (0b0011 << 4) | (0b01 << 8) | (0b0011 << 12));
        tim::ccer(t).write(0);
        tim::smcr(t).write(0b011);
        tim::psc(t).write(0);
        tim::arr(t).write(0xFFFF);
        tim::egr(t).write(tim::EGR_UG);
        tim::cr1(t).write(tim::CR1_CEN);
    }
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
            write_pin(gpio::E, pin, false);
            configure_pin(gpio::E, pin, PinMode::Output, false);
        }
        for pin in [9, 11, 13] {
            configure_pin(gpio::E, pin, PinMode::Alternate(1), false);
        }
        let t = tim::TIM1;
        tim::cr1(t).write(0);
        tim::psc(t).write(0);
        tim::arr(t).write(PWM_PERIOD - 1);
        for ch in 1..=3 {
            tim::ccr(t, ch).write(0);
        }
        // OCxM = 110 (PWM mode 1) with preload (OCxPE) on channels 1, 2 (CCMR1) and 3 (CCMR2).
        tim::ccmr1(t).write((0b110 << 4) | (1 << 3) | (0b110 << 12) | (1 << 11));
        tim::ccmr2(t).write((0b110 << 4) | (1 << 3));
        tim::ccer(t).write((1 << 0) | (1 << 4) | (1 << 8));
        tim::egr(t).write(tim::EGR_UG);
        tim::bdtr(t).write(tim::BDTR_MOE);
        tim::cr1(t).write(tim::CR1_ARPE | tim::CR1_CEN);
        PwmMotors {
            enabled: false,
            duties: [0.0; 3],
        }
    }

    /// Zero duty and drivers disabled, from any context (fault handlers).
    fn emergency_stop() {
        write_pin(gpio::E, ENABLE_PIN, false);
        for ch in 1..=3 {
            tim::ccr(tim::TIM1, ch).write(0);
        }
    }

    fn apply(&mut self) {
        for (wheel, &duty) in self.duties.iter().enumerate() {
            write_pin(gpio::E, DIR_PINS[wheel], duty < 0.0);
            let compare = libm::roundf(libm::fabsf(duty) * PWM_PERIOD as f32) as u32;
            tim::ccr(tim::TIM1, wheel + 1).write(compare.min(PWM_PERIOD));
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
        write_pin(gpio::E, ENABLE_PIN, enabled);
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
