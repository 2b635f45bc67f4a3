//! The device interrupt vector table (cortex-m-rt's `device` feature: `__INTERRUPTS`), the
//! SysTick, HardFault and default exception handlers, and the panic handler.

use cortex_m_rt::{exception, ExceptionFrame};

use super::{stm32, ActiveBoard, Fatal};

/// Device interrupts of the STM32F405/407: positions 0–81 (RM0090 Table 61, FPU = 81).
const IRQ_COUNT: usize = 82;

extern "C" {
    /// cortex-m-rt's default handler (the `DefaultHandler` below).
    fn DefaultHandler();
}

/// The link USART's interrupt.
extern "C" fn link_usart_interrupt() {
    stm32::link_irq();
}

/// Device interrupt vectors: the link USART's, the rest to `DefaultHandler`.
#[link_section = ".vector_table.interrupts"]
#[no_mangle]
#[used]
pub static __INTERRUPTS: [unsafe extern "C" fn(); IRQ_COUNT] = {
    let mut table = [DefaultHandler as unsafe extern "C" fn(); IRQ_COUNT];
    table[ActiveBoard::LINK_IRQ as usize] = link_usart_interrupt;
    table
};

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
