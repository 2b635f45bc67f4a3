//! QEMU's `netduinoplus2` (STM32F405RG model, QEMU 7.2): the emulator build of the firmware.
//!
//! QEMU models the USARTs, TIM2–5, SysTick (processor clock 168 MHz) and semihosting, but no
//! RCC, GPIO, TIM1/TIM8 or IWDG (reads 0, writes ignored). So this board skips the clock
//! set-up, takes the link on USART1 (QEMU's first `-serial`, IRQ 37), keeps LEDs and motor
//! duties in memory, has no encoders (the wheel-speed loop runs open loop) and uses the host's
//! clock (pose and heartbeat timestamps) as its safety clock (see [`SafetyClock::HostTime`]).

use stm32f4::stm32f407 as pac;

use super::semihosting;
use super::stm32;
use super::{
    clamp_duty, Board, BoardFault, BoardIo, Fatal, Leds, MotorDriver, Motors, SafetyClock,
};

/// The emulated board.
pub struct Emulator {
    motors: RecordedMotors,
    leds: Leds,
}

impl Emulator {
    /// Interrupt of the link USART, USART1 (37, RM0090 Table 61).
    pub(super) const LINK_IRQ: pac::Interrupt = pac::Interrupt::USART1;

    /// Prints what happened and ends QEMU: exit status 101 (panic), 102 (hard fault),
    /// 103 (unexpected interrupt).
    pub(super) fn fatal(what: Fatal<'_>) -> ! {
        use core::fmt::Write;
        let mut console = semihosting::Console;
        let code = match what {
            Fatal::Panic(info) => {
                let _ = writeln!(console, "FATAL: {info}");
                101
            }
            Fatal::HardFault => {
                let _ = writeln!(console, "FATAL: hard fault");
                102
            }
            Fatal::UnexpectedInterrupt(irqn) => {
                let _ = writeln!(console, "FATAL: unexpected interrupt {irqn}");
                103
            }
        };
        semihosting::exit(code)
    }

    /// The LEDs as last set (there is no GPIO model to show them).
    pub fn leds(&self) -> Leds {
        self.leds
    }
}

super::stm32_clock_link_and_watchdog!(Emulator, SafetyClock::HostTime);

impl Emulator {
    /// `step_cost` from SysTick ticks: instructions under `-icount shift=0`.
    fn step_cost_of(ticks: u64) -> u32 {
        // Under `-icount shift=0` one instruction is one virtual nanosecond and SysTick counts
        // 0.168 ticks per nanosecond: instructions = ticks · 1000 / 168.
        (ticks * 1_000 / u64::from(super::SYSTICK_HZ / 1_000_000)).min(u64::from(u32::MAX)) as u32
    }
}

impl BoardIo for Emulator {
    const EMULATED: bool = true;

    fn fault(&self) -> Option<BoardFault> {
        None
    }

    fn reset_by_watchdog(&self) -> bool {
        false
    }

    fn boot_nonce(&mut self) -> u64 {
        // QEMU models no RNG: the host's wall clock (semihosting SYS_TIME, seconds) and
        // SYS_CLOCK (centiseconds since QEMU started) with the SysTick count.
        let seconds = u64::from(semihosting::time_seconds());
        let centis = u64::from(semihosting::clock_centiseconds());
        (seconds << 32) ^ (centis << 16) ^ super::stm32::ticks()
    }
    fn link_key(&self) -> omniadrc_core::protocol::LinkKey {
        omniadrc_core::protocol::LinkKey::from_sector(&super::stm32::key_sector())
    }
}

impl Motors for Emulator {
    type Driver = RecordedMotors;
    /// No encoders on the emulator (the value is never used).
    const ENCODER_COUNTS_PER_REV: u32 = 1;

    fn motors(&mut self) -> &mut RecordedMotors {
        &mut self.motors
    }

    fn encoder_counts(&mut self) -> Option<[u16; 3]> {
        None
    }
}

impl Board for Emulator {
    const NAME: &'static str = "qemu-netduinoplus2";

    fn init() -> Self {
        super::claim_board();
        stm32::stack_guard_init();
        stm32::systick_init();
        // QEMU ignores the baud rate; the value is the real one for an 84 MHz APB2.
        stm32::link_init(
            pac::USART1::PTR,
            stm32::usart_brr(84_000_000, 115_200),
            Self::LINK_IRQ,
        );
        Emulator {
            motors: RecordedMotors::default(),
            leds: Leds::default(),
        }
    }

    super::stm32_main_loop_io!();

    fn set_leds(&mut self, leds: Leds) {
        self.leds = leds;
    }

    fn start_watchdog(&mut self) {
        // Not modelled by QEMU 7.2; written anyway so both builds run the same sequence.
        stm32::iwdg_start(super::WATCHDOG_PRESCALER, super::WATCHDOG_RELOAD);
    }

    fn console(&mut self, text: &str) {
        semihosting::write_str(text);
    }

    fn exit(code: u32) -> ! {
        semihosting::exit(code)
    }

    fn stack_used() -> Option<usize> {
        extern "C" {
            static _stack_start: u32;
            static _stack_end: u32;
        }
        let top = core::ptr::addr_of!(_stack_start) as usize;
        // Above the MPU's no-access stack guard (reading it would fault).
        let guard = stm32::STACK_GUARD_BYTES;
        let mut at =
            ((core::ptr::addr_of!(_stack_end) as usize + guard - 1) & !(guard - 1)) + guard;
        // The paint is scrubbed from the top down; the first unpainted word from the bottom
        // is the deepest point reached.
        while at < top {
            // SAFETY: [_stack_end, _stack_start) is the RAM reserved for the stack.
            let word = unsafe { core::ptr::read_volatile(at as *const u32) };
            if word != cortex_m_rt::STACK_PAINT_VALUE {
                break;
            }
            at += 4;
        }
        Some(top - at)
    }
}

/// Motor outputs kept in memory (TIM1 and GPIO are not modelled by QEMU).
#[derive(Debug, Default)]
pub struct RecordedMotors {
    enabled: bool,
    duties: [f32; 3],
    /// Number of `set_duties` calls (diagnostics).
    pub updates: u32,
}

impl MotorDriver for RecordedMotors {
    fn set_enabled(&mut self, enabled: bool) {
        if !enabled {
            self.duties = [0.0; 3];
        }
        self.enabled = enabled;
    }

    fn is_enabled(&self) -> bool {
        self.enabled
    }

    fn set_duties(&mut self, duties: [f32; 3]) {
        self.updates = self.updates.wrapping_add(1);
        self.duties = if self.enabled {
            duties.map(clamp_duty)
        } else {
            [0.0; 3]
        };
    }

    fn duties(&self) -> [f32; 3] {
        self.duties
    }
}
