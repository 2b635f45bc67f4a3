//! What the supervisor needs of a board, as three narrow traits: its clock ([`Clock`]), its
//! motors and encoders ([`Motors`], through a [`MotorDriver`]) and the sending half of its
//! link ([`LinkOut`]); [`BoardIo`] adds the board's start-up state. The firmware implements
//! them on the real board and on QEMU's model; the supervisor's tests implement them on a
//! simulated board whose clock they set.

/// Which clock the link-loss watchdog (50 ms → zero command, 150 ms → disarm) measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SafetyClock {
    /// The board's own timer (SysTick): the real board, where time is physical.
    BoardTimer,
    /// The emulator: the host's clock. It reads the newest `host_time_us` that the host sent,
    /// in a pose accepted by the pose gate or in a heartbeat (the host's time-only frame), and
    /// never goes back while a session lasts. Between two frames it depends on the session
    /// (`Hello`'s `virtual_time`):
    ///
    /// - **virtual time** (a lockstep run, whose timestamps are the simulated robot's time):
    ///   the clock does not advance on its own, so the run gives the same result however
    ///   slowly the host or QEMU runs (a stalled host stalls the board's time with it). During
    ///   a blackout the host keeps sending heartbeats (never a pose), so the 50 / 150 ms rules
    ///   fire on its time exactly as they would on the real board's timer. One rule on QEMU's
    ///   clock backs it up: a host silent (no pose, no heartbeat) for
    ///   [`HOST_SILENCE_BACKSTOP_US`](super::HOST_SILENCE_BACKSTOP_US) is taken as gone, and
    ///   the clock runs on QEMU's time from the newest frame.
    /// - **real time** (live sources, and before any session): the clock runs on by QEMU's
    ///   time since the newest frame, as a real board's timer would, so a host that dies is
    ///   judged by the same 50 / 150 ms as on the Discovery.
    HostTime,
}

/// The four LEDs of the Discovery (LD3–LD6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Leds {
    /// Green (PD12): a valid pose arrived within the link timeout.
    pub link_ok: bool,
    /// Orange (PD13): armed (motors may move).
    pub armed: bool,
    /// Red (PD14): fault (board fault, link loss disarm, panic).
    pub fault: bool,
    /// Blue (PD15): heartbeat, toggled by the main loop.
    pub heartbeat: bool,
}

/// Error counters of the link UART since reset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkErrors {
    /// Hardware overruns (a byte arrived before the previous one was read).
    pub rx_overruns: u32,
    /// Bytes with framing or noise errors (dropped).
    pub rx_framing: u32,
    /// Bytes dropped because the receive ring was full.
    pub rx_dropped: u32,
    /// Frames not sent because the transmit ring was full.
    pub tx_dropped: u32,
}

/// A fault the board found at start-up: the firmware refuses to arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoardFault {
    /// The 8 MHz crystal or the PLL did not come up: the chip runs on its 16 MHz HSI, the
    /// link baud rate and the time base are wrong.
    ClockSetup,
}

/// Three motor outputs (PWM duty and direction per wheel, and a common enable).
pub trait MotorDriver {
    /// Enables or disables the drivers. Disabling also sets every duty to zero.
    fn set_enabled(&mut self, enabled: bool);
    /// `true` while the drivers are enabled.
    fn is_enabled(&self) -> bool;
    /// Signed duties per wheel, each clamped to [−1, 1] (NaN → 0): the sign sets the direction
    /// pin, the magnitude the PWM duty. Ignored (kept at zero) while disabled.
    fn set_duties(&mut self, duties: [f32; 3]);
    /// The duties in force now (after clamping; zero while disabled).
    fn duties(&self) -> [f32; 3];
}

/// A motor driver that keeps its outputs in memory: the host's board (`HostBoard` of the
/// Python bindings) and the supervisor's tests. Duties clamped with [`clamp_duty`], zero while
/// disabled.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct MemoryMotors {
    enabled: bool,
    duties: [f32; 3],
}

impl MotorDriver for MemoryMotors {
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

/// Clamps a duty to [−1, 1]; NaN gives 0.
pub fn clamp_duty(duty: f32) -> f32 {
    if duty.is_nan() {
        0.0
    } else {
        duty.clamp(-1.0, 1.0)
    }
}

/// The board's time.
pub trait Clock {
    /// Which clock the link rules measure (see [`SafetyClock`]).
    const SAFETY_CLOCK: SafetyClock;
    /// Microseconds since start-up (the board's own timer, SysTick on the chip).
    fn micros(&self) -> u64;
    /// Processor-clock ticks since start-up (168 MHz on the chip), for the step cost.
    fn ticks(&self) -> u64;
    /// Converts ticks spent in a control step into the unit reported as `step_cost`: CPU
    /// cycles on the real board, instructions on the emulator under `-icount shift=0`.
    fn step_cost(ticks: u64) -> u32;
}

/// The motor outputs and the wheel encoders.
pub trait Motors {
    /// The motor outputs.
    type Driver: MotorDriver;
    /// Encoder counts per wheel revolution (after quadrature decoding).
    const ENCODER_COUNTS_PER_REV: u32;
    /// The motor outputs.
    fn motors(&mut self) -> &mut Self::Driver;
    /// Raw 16-bit counters of the three wheel encoders (wrapping), or `None` on a board
    /// without encoders (the wheel-speed loop then runs open loop).
    fn encoder_counts(&mut self) -> Option<[u16; 3]>;
}

/// The sending half of the link (the receiving half is the main loop's: it hands each byte
/// to [`Supervisor::receive`](super::Supervisor::receive)).
pub trait LinkOut {
    /// Queues a whole frame for transmission; returns the bytes queued (0, and counted in
    /// [`LinkErrors::tx_dropped`], when the transmit ring has no room for all of it).
    fn link_write(&mut self, bytes: &[u8]) -> usize;
    /// Link error counters since start-up.
    fn link_errors(&self) -> LinkErrors;
}

/// Everything the supervisor uses of a board.
pub trait BoardIo: Clock + Motors + LinkOut {
    /// `true` for the QEMU build (telemetry flag `EMULATOR`; `step_cost` in instructions).
    const EMULATED: bool;
    /// A fault found at start-up, if any (the supervisor then refuses to arm).
    fn fault(&self) -> Option<BoardFault>;
    /// `true` when the last reset was caused by the independent watchdog.
    fn reset_by_watchdog(&self) -> bool;
    /// A number drawn once per boot (hardware random generator on the chip), reported in
    /// `SessionReply` and `StatusReport` so that a host sees a reboot. Called once, at start.
    fn boot_nonce(&mut self) -> u64;
    /// The link key (the last flash sector on the chip, 0x080E_0000; see
    /// [`LinkKey::from_sector`](crate::protocol::LinkKey::from_sector)). Read once, at start.
    fn link_key(&self) -> crate::protocol::LinkKey;
}
