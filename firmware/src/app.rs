//! The firmware's main loop around the core's board supervisor
//! ([`omniadrc_core::supervisor::Supervisor`]: commands, arming, the safety rules, the time
//! grid, telemetry). This module only moves bytes from the link UART to the supervisor, lets
//! it apply its rules, feeds the independent watchdog after them, shows the LEDs and sleeps.

pub use omniadrc_core::supervisor::{
    Status, Supervisor, DISARM_AFTER_US, HOST_SILENCE_BACKSTOP_US, MAX_CATCH_UP_STEPS,
    OCCLUSION_RIDE_THROUGH_US, RULE_LEAD_US, ZERO_COMMAND_AFTER_US,
};

use crate::board::Board;

/// Bytes decoded per main-loop pass at most (bounded work between watchdog refreshes).
const BYTES_PER_PASS: usize = 1024;

/// Start-up: the board's start-up state into the supervisor (motors disabled), then the
/// independent watchdog.
pub fn start<B: Board>(supervisor: &mut Supervisor, board: &mut B) {
    supervisor.start(board);
    board.start_watchdog();
    board.set_leds(supervisor.leds(board.micros()));
}

/// One pass of the main loop: the received bytes (at most [`BYTES_PER_PASS`]), the rules on
/// the safety clock, then the watchdog (fed only after the rules ran) and the LEDs. Sleeps
/// until the next interrupt (SysTick at the latest, 1 ms) when nothing arrived.
pub fn poll<B: Board>(supervisor: &mut Supervisor, board: &mut B) {
    let mut handled = 0;
    while handled < BYTES_PER_PASS {
        let Some(byte) = board.link_read() else { break };
        handled += 1;
        supervisor.receive(board, byte);
    }
    supervisor.update(board);
    board.feed_watchdog();
    board.set_leds(supervisor.leds(board.micros()));
    if handled == 0 {
        board.wait_for_interrupt();
    }
}
