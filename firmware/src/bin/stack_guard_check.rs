//! On-chip check of the stack guard (emulator build): the board's `init` puts a no-access MPU
//! region just above the static data, where an overflowing stack would write first. This image
//! reads that region; the read must fault (HardFault: QEMU exits with status 102). Reaching
//! the end means there is no guard: exit status 1.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use omniadrc_firmware::board::{probe_stack_guard, ActiveBoard, Board};

#[entry]
fn main() -> ! {
    let mut board = ActiveBoard::init();
    board.console("stack_guard_check: reading the stack guard (must fault)\n");
    let word = probe_stack_guard();
    board.console("stack_guard_check: FAIL, the guard was readable\n");
    let _ = word;
    ActiveBoard::exit(1)
}
