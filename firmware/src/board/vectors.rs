//! The exception handlers (cortex-m-rt's `#[exception]`), the link USART's interrupt
//! handler (the `stm32f4` PAC's `#[interrupt]`: its `rt` feature provides the device interrupt
//! vector table, every other device interrupt goes to `DefaultHandler`), and the panic handler.

use cortex_m_rt::{exception, ExceptionFrame};
use stm32f4::stm32f407::interrupt;
#[cfg(feature = "board-discovery")]
use stm32f4::stm32f407::Interrupt;

use super::{stm32, ActiveBoard, Fatal};

/// The link USART's interrupt on the emulator: USART1.
#[cfg(feature = "board-emulator")]
#[interrupt]
fn USART1() {
    stm32::link_irq();
}

/// USART2's interrupt: the link's on the Discovery unless `OMNIADRC_LINK_PINS` chose USART3
/// (then it is never enabled, and treated as any unexpected interrupt).
#[cfg(feature = "board-discovery")]
#[interrupt]
fn USART2() {
    link_or_unexpected(Interrupt::USART2);
}

/// USART3's interrupt: the link's on the Discovery with `OMNIADRC_LINK_PINS=usart3-pd8-pd9`.
#[cfg(feature = "board-discovery")]
#[interrupt]
fn USART3() {
    link_or_unexpected(Interrupt::USART3);
}

/// The link's interrupt handler when `irq` is the link USART's, else the fatal path of an
/// interrupt without a handler (the build-time choice folds this to one of the two).
#[cfg(feature = "board-discovery")]
#[inline(always)]
fn link_or_unexpected(irq: Interrupt) {
    if irq == ActiveBoard::LINK_IRQ {
        stm32::link_irq();
    } else {
        ActiveBoard::fatal(Fatal::UnexpectedInterrupt(irq as i16))
    }
}

#[exception]
fn SysTick() {
    stm32::systick_tick();
}

#[exception]
unsafe fn HardFault(_frame: &ExceptionFrame) -> ! {
    ActiveBoard::fatal(Fatal::HardFault)
}

#[exception]
unsafe fn DefaultHandler(irqn: i16) -> ! {
    ActiveBoard::fatal(Fatal::UnexpectedInterrupt(irqn))
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    ActiveBoard::fatal(Fatal::Panic(info))
}
