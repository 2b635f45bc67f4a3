//! Link bring-up image: echoes every byte received on the link UART, on either board.
//!
//! On the emulator: `scripts/firmware.sh emulate --image link_echo --port N`, then connect to
//! `127.0.0.1:N`. On the Discovery: flash it and talk to USART2 (PA2/PA3) through the ESP32
//! bridge or a USB-serial adapter at `OMNIADRC_LINK_BAUD`.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use omniadrc_firmware::board::{ActiveBoard, Board, LinkOut};

/// Transmit ring capacity of the board's link (bytes).
const TX_RING: usize = 1024;

#[entry]
fn main() -> ! {
    let mut board = ActiveBoard::init();
    board.console("link_echo: ready\n");
    let mut chunk = [0u8; 64];
    loop {
        let mut n = 0;
        while n < chunk.len() {
            match board.link_read() {
                Some(byte) => {
                    chunk[n] = byte;
                    n += 1;
                }
                None => break,
            }
        }
        if n == 0 {
            board.wait_for_interrupt();
            continue;
        }
        while board.link_tx_pending() + n > TX_RING {
            board.wait_for_interrupt();
        }
        board.link_write(&chunk[..n]);
    }
}
