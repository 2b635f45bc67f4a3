//! The robot's firmware: link frames in, one control step of the core's controller per pose,
//! motors and telemetry out (see the `app` module of the library for the state machine and
//! the safety rules; `board` for the two boards).
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use omniadrc_firmware::app::{self, Supervisor};
use omniadrc_firmware::board::{ActiveBoard, Board, StaticSlot};

/// The application state, in static RAM (so the size report shows it).
static APP: StaticSlot<Supervisor> = StaticSlot::new();

#[entry]
fn main() -> ! {
    let mut board = ActiveBoard::init();
    board.console("omniadrc firmware: ");
    board.console(ActiveBoard::NAME);
    board.console(", link up\n");
    let supervisor = APP.put(Supervisor::new());
    app::start(supervisor, &mut board);
    loop {
        app::poll(supervisor, &mut board);
    }
}
