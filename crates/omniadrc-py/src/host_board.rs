//! `HostBoard`: the board's supervisor (`omniadrc_core::supervisor`, the code the firmware
//! runs) on the host, behind a byte stream, for `stream --port hostboard://` and for tests of
//! the host session that need a real board but not an emulated chip.
//!
//! Only the board support is written here, as the firmware's `board/` does for the chip: a
//! clock the caller sets (µs, never going back), motors kept in memory (duties clamped to
//! [−1, 1], zero when disabled), no wheel encoders, and an output buffer for what the board
//! sends. It follows the emulator's clock rule ([`SafetyClock::HostTime`]): in a virtual-time
//! session the safety clock is the host's time carried by its frames; in a real-time session
//! it is the clock the caller sets, as a board timer. Its state flags say `emulator`.

use omniadrc_core::protocol::auth::KEY_LEN;
use omniadrc_core::protocol::LinkKey;
use omniadrc_core::supervisor::{
    BoardFault, BoardIo, Clock, LinkErrors, LinkOut, MemoryMotors, MotorDriver, Motors,
    SafetyClock, Supervisor,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;

/// The host's board support: clock, motors, link output.
struct HostIo {
    now_us: u64,
    motors: MemoryMotors,
    sent: Vec<u8>,
    boot_nonce: u64,
    key: LinkKey,
}

/// Clock ticks per µs (the Discovery's SysTick, 168 MHz), so `step_cost` reads as on the chip.
const TICKS_PER_US: u64 = 168;

impl Clock for HostIo {
    const SAFETY_CLOCK: SafetyClock = SafetyClock::HostTime;
    fn micros(&self) -> u64 {
        self.now_us
    }
    fn ticks(&self) -> u64 {
        self.now_us * TICKS_PER_US
    }
    fn step_cost(ticks: u64) -> u32 {
        ticks.min(u64::from(u32::MAX)) as u32
    }
}

impl Motors for HostIo {
    type Driver = MemoryMotors;
    const ENCODER_COUNTS_PER_REV: u32 = 1;
    fn motors(&mut self) -> &mut MemoryMotors {
        &mut self.motors
    }
    fn encoder_counts(&mut self) -> Option<[u16; 3]> {
        None
    }
}

impl LinkOut for HostIo {
    fn link_write(&mut self, bytes: &[u8]) -> usize {
        self.sent.extend_from_slice(bytes);
        bytes.len()
    }
    fn link_errors(&self) -> LinkErrors {
        LinkErrors::default()
    }
}

impl BoardIo for HostIo {
    const EMULATED: bool = true;
    fn fault(&self) -> Option<BoardFault> {
        None
    }
    fn reset_by_watchdog(&self) -> bool {
        false
    }
    fn boot_nonce(&mut self) -> u64 {
        self.boot_nonce
    }
    fn link_key(&self) -> LinkKey {
        self.key
    }
}

/// HostBoard(boot_nonce, key=None)
/// --
///
/// The board's supervisor on the host (the firmware's decision logic, from the core), fed
/// bytes and read back as a serial port would be. ``boot_nonce``: the nonce this "boot"
/// reports in every session reply (a fresh random one per board, as the chip's RNG gives).
/// ``key``: the 32 bytes of its key sector (a key file, or the insecure marker); ``None`` is
/// an erased sector: the board has no key and refuses to arm.
/// Time is the caller's: ``now_us`` (µs, any origin, never decreasing) in every call.
#[pyclass(name = "HostBoard", module = "omniadrc._native")]
pub struct HostBoard {
    supervisor: Box<Supervisor>,
    io: HostIo,
}

impl HostBoard {
    fn set_time(&mut self, now_us: u64) -> PyResult<()> {
        if now_us < self.io.now_us {
            return Err(PyValueError::new_err(format!(
                "the board's clock cannot go back: {now_us} µs after {} µs",
                self.io.now_us
            )));
        }
        self.io.now_us = now_us;
        Ok(())
    }
}

#[pymethods]
impl HostBoard {
    #[new]
    #[pyo3(signature = (boot_nonce, key = None))]
    fn new(boot_nonce: u64, key: Option<&[u8]>) -> PyResult<Self> {
        let key = match key {
            None => LinkKey::Missing,
            Some(bytes) => {
                let sector: &[u8; KEY_LEN] = bytes.try_into().map_err(|_| {
                    PyValueError::new_err(format!(
                        "a key sector holds {KEY_LEN} bytes, got {}",
                        bytes.len()
                    ))
                })?;
                LinkKey::from_sector(sector)
            }
        };
        let mut board = HostBoard {
            supervisor: Box::new(Supervisor::new()),
            io: HostIo {
                now_us: 0,
                motors: MemoryMotors::default(),
                sent: Vec::new(),
                boot_nonce,
                key,
            },
        };
        board.supervisor.start(&mut board.io);
        Ok(board)
    }

    /// Hands received bytes to the board at ``now_us``: each byte to the supervisor, and one
    /// main-loop pass (its rules) after every frame delimiter and at the end, as the
    /// firmware's loop does.
    fn receive(&mut self, data: &[u8], now_us: u64) -> PyResult<()> {
        self.set_time(now_us)?;
        for &byte in data {
            self.supervisor.receive(&mut self.io, byte);
            if byte == 0 {
                self.supervisor.update(&mut self.io);
            }
        }
        self.supervisor.update(&mut self.io);
        Ok(())
    }

    /// One main-loop pass without input at ``now_us`` (the board's timer rules).
    fn update(&mut self, now_us: u64) -> PyResult<()> {
        self.set_time(now_us)?;
        self.supervisor.update(&mut self.io);
        Ok(())
    }

    /// What the board sent since the last call (frames, COBS-encoded, delimited by 0x00).
    fn take_output<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyBytes> {
        let out = PyBytes::new(py, &self.io.sent);
        self.io.sent.clear();
        out
    }

    /// Bytes waiting in the output.
    #[getter]
    fn pending(&self) -> usize {
        self.io.sent.len()
    }

    /// The motor driver is enabled (the board is armed).
    #[getter]
    fn motors_enabled(&self) -> bool {
        self.io.motors.is_enabled()
    }

    /// The three motor duties, each in [−1, 1]; zero while disabled.
    #[getter]
    fn motor_duties(&self) -> [f32; 3] {
        self.io.motors.duties()
    }

    /// Armed.
    #[getter]
    fn armed(&self) -> bool {
        self.supervisor.status().armed
    }

    /// A trajectory is running.
    #[getter]
    fn running(&self) -> bool {
        self.supervisor.status().running
    }

    /// Control steps of the current trajectory.
    #[getter]
    fn steps(&self) -> u32 {
        self.supervisor.status().steps
    }

    /// The board's clock, µs.
    #[getter]
    fn now_us(&self) -> u64 {
        self.io.now_us
    }
}
