//! Memory-mapped registers of the STM32F405/407 and the Cortex-M4 core, by address.
//!
//! Addresses and bit positions follow ST's reference manual RM0090 (rev 19, "STM32F405/415,
//! STM32F407/417, STM32F427/437 and STM32F429/439") and ARM's ARMv7-M Architecture Reference
//! Manual (system control space). Only what the firmware uses is listed; no PAC is needed.

#![allow(dead_code)] // a register map: each board uses part of it

/// One 32-bit memory-mapped register.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Reg(pub usize);

impl Reg {
    /// The register `offset` bytes after `base`.
    #[inline(always)]
    pub const fn at(base: usize, offset: usize) -> Self {
        Reg(base + offset)
    }

    /// Volatile read.
    #[inline(always)]
    pub fn read(self) -> u32 {
        // SAFETY: every `Reg` in this module names a device register of the STM32F4 memory
        // map; a volatile 32-bit access to it has no effect on Rust-visible memory.
        unsafe { core::ptr::read_volatile(self.0 as *const u32) }
    }

    /// Volatile write.
    #[inline(always)]
    pub fn write(self, value: u32) {
        // SAFETY: as in `read`.
        unsafe { core::ptr::write_volatile(self.0 as *mut u32, value) }
    }

    /// Read-modify-write (not atomic: callers that share a register with an interrupt handler
    /// wrap it in a critical section).
    #[inline(always)]
    pub fn modify(self, f: impl FnOnce(u32) -> u32) {
        self.write(f(self.read()));
    }

    /// Sets the bits of `mask`.
    #[inline(always)]
    pub fn set_bits(self, mask: u32) {
        self.modify(|v| v | mask);
    }

    /// Clears the bits of `mask`.
    #[inline(always)]
    pub fn clear_bits(self, mask: u32) {
        self.modify(|v| v & !mask);
    }
}

/// True random number generator (RM0090 §24, base 0x5006_0800; clocked by PLL48CLK).
pub mod rng {
    use super::Reg;
    /// RNG base address.
    pub const BASE: usize = 0x5006_0800;
    /// RNG_CR: RNGEN bit 2.
    pub const CR: Reg = Reg::at(BASE, 0x00);
    /// RNG_SR: DRDY bit 0, CECS 1, SECS 2.
    pub const SR: Reg = Reg::at(BASE, 0x04);
    /// RNG_DR: 32 random bits when DRDY.
    pub const DR: Reg = Reg::at(BASE, 0x08);
}

/// The 96-bit unique device ID (RM0090 §39.1, base 0x1FFF_7A10).
pub mod uid {
    use super::Reg;
    /// The three words of the ID.
    pub const WORDS: [Reg; 3] = [
        Reg::at(0x1FFF_7A10, 0),
        Reg::at(0x1FFF_7A10, 4),
        Reg::at(0x1FFF_7A10, 8),
    ];
}

/// Reset and clock control (RM0090 §7.3, base 0x4002_3800).
pub mod rcc {
    use super::Reg;
    /// RCC base address.
    pub const BASE: usize = 0x4002_3800;
    /// RCC_CR: clock control (HSEON bit 16, HSERDY 17, PLLON 24, PLLRDY 25).
    pub const CR: Reg = Reg::at(BASE, 0x00);
    /// RCC_PLLCFGR: PLLM [5:0], PLLN [14:6], PLLP [17:16], PLLSRC 22, PLLQ [27:24].
    pub const PLLCFGR: Reg = Reg::at(BASE, 0x04);
    /// RCC_CFGR: SW [1:0], SWS [3:2], HPRE [7:4], PPRE1 [12:10], PPRE2 [15:13].
    pub const CFGR: Reg = Reg::at(BASE, 0x08);
    /// RCC_AHB1ENR: GPIOA..GPIOE clock enables (bits 0..4).
    pub const AHB1ENR: Reg = Reg::at(BASE, 0x30);
    /// RCC_AHB2ENR: RNGEN bit 6.
    pub const AHB2ENR: Reg = Reg::at(BASE, 0x34);
    /// RCC_APB1ENR: TIM2 0, TIM3 1, TIM4 2, TIM5 3, USART2 17, USART3 18, PWR 28.
    pub const APB1ENR: Reg = Reg::at(BASE, 0x40);
    /// RCC_APB2ENR: TIM1 0, TIM8 1, USART1 4, USART6 5.
    pub const APB2ENR: Reg = Reg::at(BASE, 0x44);
    /// RCC_CSR: reset flags (IWDGRSTF bit 29), RMVF bit 24 clears them.
    pub const CSR: Reg = Reg::at(BASE, 0x74);

    /// RCC_CR.HSEON.
    pub const CR_HSEON: u32 = 1 << 16;
    /// RCC_CR.HSERDY.
    pub const CR_HSERDY: u32 = 1 << 17;
    /// RCC_CR.PLLON.
    pub const CR_PLLON: u32 = 1 << 24;
    /// RCC_CR.PLLRDY.
    pub const CR_PLLRDY: u32 = 1 << 25;
    /// RCC_PLLCFGR.PLLSRC: HSE is the PLL input.
    pub const PLLCFGR_PLLSRC_HSE: u32 = 1 << 22;
    /// RCC_CFGR.SW = PLL.
    pub const CFGR_SW_PLL: u32 = 0b10;
    /// RCC_CFGR.SWS mask.
    pub const CFGR_SWS_MASK: u32 = 0b11 << 2;
    /// RCC_CFGR.SWS = PLL.
    pub const CFGR_SWS_PLL: u32 = 0b10 << 2;
    /// RCC_CFGR.PPRE1 = AHB/4 (APB1 at 42 MHz).
    pub const CFGR_PPRE1_DIV4: u32 = 0b101 << 10;
    /// RCC_CFGR.PPRE2 = AHB/2 (APB2 at 84 MHz).
    pub const CFGR_PPRE2_DIV2: u32 = 0b100 << 13;
}

/// Embedded flash interface (RM0090 §3.9, base 0x4002_3C00).
pub mod flash {
    use super::Reg;
    /// FLASH_ACR: LATENCY [2:0], PRFTEN 8, ICEN 9, DCEN 10.
    pub const ACR: Reg = Reg::at(0x4002_3C00, 0x00);
    /// Five wait states: 150 < HCLK ≤ 168 MHz at 2.7–3.6 V (RM0090 Table 10).
    pub const ACR_LATENCY_5WS: u32 = 5;
    /// Prefetch, instruction cache and data cache enables.
    pub const ACR_PRFTEN_ICEN_DCEN: u32 = (1 << 8) | (1 << 9) | (1 << 10);
}

/// General-purpose I/O ports (RM0090 §8.4): GPIOx base = 0x4002_0000 + 0x400 · x.
pub mod gpio {
    use super::Reg;
    /// Port A.
    pub const A: usize = 0x4002_0000;
    /// Port B.
    pub const B: usize = 0x4002_0400;
    /// Port C.
    pub const C: usize = 0x4002_0800;
    /// Port D.
    pub const D: usize = 0x4002_0C00;
    /// Port E.
    pub const E: usize = 0x4002_1000;
    /// GPIOx_MODER: 2 bits per pin (00 input, 01 output, 10 alternate function, 11 analog).
    pub const fn moder(port: usize) -> Reg {
        Reg::at(port, 0x00)
    }
    /// GPIOx_OSPEEDR: 2 bits per pin.
    pub const fn ospeedr(port: usize) -> Reg {
        Reg::at(port, 0x08)
    }
    /// GPIOx_PUPDR: 2 bits per pin (00 none, 01 pull-up, 10 pull-down).
    pub const fn pupdr(port: usize) -> Reg {
        Reg::at(port, 0x0C)
    }
    /// GPIOx_BSRR: write 1 to bit n sets pin n, to bit n + 16 resets it (atomic).
    pub const fn bsrr(port: usize) -> Reg {
        Reg::at(port, 0x18)
    }
    /// GPIOx_AFRL (pins 0–7) / GPIOx_AFRH (pins 8–15): 4 bits per pin.
    pub const fn afr(port: usize, pin: u32) -> Reg {
        Reg::at(port, if pin < 8 { 0x20 } else { 0x24 })
    }
}

/// USART (RM0090 §30.6).
pub mod usart {
    use super::Reg;
    /// USART1 base (APB2). QEMU netduinoplus2: the first `-serial`.
    pub const USART1: usize = 0x4001_1000;
    /// USART2 base (APB1). QEMU netduinoplus2: the second `-serial`.
    pub const USART2: usize = 0x4000_4400;
    /// USART3 base (APB1).
    pub const USART3: usize = 0x4000_4800;
    /// USART_SR: status.
    pub const fn sr(base: usize) -> Reg {
        Reg::at(base, 0x00)
    }
    /// USART_DR: data.
    pub const fn dr(base: usize) -> Reg {
        Reg::at(base, 0x04)
    }
    /// USART_BRR: baud rate (mantissa [15:4], fraction [3:0] with OVER8 = 0).
    pub const fn brr(base: usize) -> Reg {
        Reg::at(base, 0x08)
    }
    /// USART_CR1: control 1.
    pub const fn cr1(base: usize) -> Reg {
        Reg::at(base, 0x0C)
    }
    /// SR.FE: framing error.
    pub const SR_FE: u32 = 1 << 1;
    /// SR.NF: noise detected.
    pub const SR_NF: u32 = 1 << 2;
    /// SR.ORE: overrun.
    pub const SR_ORE: u32 = 1 << 3;
    /// SR.RXNE: a received byte waits in DR.
    pub const SR_RXNE: u32 = 1 << 5;
    /// SR.TXE: DR can take the next byte.
    pub const SR_TXE: u32 = 1 << 7;
    /// CR1.RE: receiver enable.
    pub const CR1_RE: u32 = 1 << 2;
    /// CR1.TE: transmitter enable.
    pub const CR1_TE: u32 = 1 << 3;
    /// CR1.RXNEIE: interrupt on RXNE (and ORE).
    pub const CR1_RXNEIE: u32 = 1 << 5;
    /// CR1.TXEIE: interrupt on TXE.
    pub const CR1_TXEIE: u32 = 1 << 7;
    /// CR1.UE: USART enable.
    pub const CR1_UE: u32 = 1 << 13;
}

/// General-purpose and advanced-control timers (RM0090 §17, §18): register offsets.
pub mod tim {
    use super::Reg;
    /// TIM1 (advanced-control, APB2, timer clock 168 MHz). Not modelled by QEMU.
    pub const TIM1: usize = 0x4001_0000;
    /// TIM8 (advanced-control, APB2, timer clock 168 MHz). Not modelled by QEMU.
    pub const TIM8: usize = 0x4001_0400;
    /// TIM2 (32-bit, APB1, timer clock 84 MHz).
    pub const TIM2: usize = 0x4000_0000;
    /// TIM3 (16-bit, APB1, timer clock 84 MHz).
    pub const TIM3: usize = 0x4000_0400;
    /// TIMx_CR1: CEN bit 0, ARPE bit 7.
    pub const fn cr1(base: usize) -> Reg {
        Reg::at(base, 0x00)
    }
    /// TIMx_SMCR: SMS [2:0] (011 = encoder mode 3).
    pub const fn smcr(base: usize) -> Reg {
        Reg::at(base, 0x08)
    }
    /// TIMx_EGR: UG bit 0.
    pub const fn egr(base: usize) -> Reg {
        Reg::at(base, 0x14)
    }
    /// TIMx_CCMR1: channels 1 and 2 (output: OCxM, OCxPE; input: CCxS, ICxF).
    pub const fn ccmr1(base: usize) -> Reg {
        Reg::at(base, 0x18)
    }
    /// TIMx_CCMR2: channels 3 and 4.
    pub const fn ccmr2(base: usize) -> Reg {
        Reg::at(base, 0x1C)
    }
    /// TIMx_CCER: CCxE enables (bits 0, 4, 8, 12) and polarities.
    pub const fn ccer(base: usize) -> Reg {
        Reg::at(base, 0x20)
    }
    /// TIMx_CNT: counter.
    pub const fn cnt(base: usize) -> Reg {
        Reg::at(base, 0x24)
    }
    /// TIMx_PSC: prescaler.
    pub const fn psc(base: usize) -> Reg {
        Reg::at(base, 0x28)
    }
    /// TIMx_ARR: auto-reload.
    pub const fn arr(base: usize) -> Reg {
        Reg::at(base, 0x2C)
    }
    /// TIMx_CCRn: compare value of channel n (1–4).
    pub const fn ccr(base: usize, channel: usize) -> Reg {
        Reg::at(base, 0x30 + 4 * channel)
    }
    /// TIMx_BDTR (TIM1/TIM8 only): MOE bit 15, main output enable.
    pub const fn bdtr(base: usize) -> Reg {
        Reg::at(base, 0x44)
    }
    /// CR1.CEN.
    pub const CR1_CEN: u32 = 1;
    /// CR1.ARPE.
    pub const CR1_ARPE: u32 = 1 << 7;
    /// EGR.UG.
    pub const EGR_UG: u32 = 1;
    /// BDTR.MOE.
    pub const BDTR_MOE: u32 = 1 << 15;
}

/// Independent watchdog (RM0090 §21.4, base 0x4000_3000), clocked by the ~32 kHz LSI.
pub mod iwdg {
    use super::Reg;
    /// IWDG_KR: key register.
    pub const KR: Reg = Reg::at(0x4000_3000, 0x00);
    /// IWDG_PR: prescaler (0 = /4 … 6 = /256).
    pub const PR: Reg = Reg::at(0x4000_3000, 0x04);
    /// IWDG_RLR: reload value (12 bits).
    pub const RLR: Reg = Reg::at(0x4000_3000, 0x08);
    /// KR value that starts the watchdog.
    pub const KEY_START: u32 = 0xCCCC;
    /// KR value that reloads the counter.
    pub const KEY_REFRESH: u32 = 0xAAAA;
    /// KR value that unlocks PR and RLR.
    pub const KEY_UNLOCK: u32 = 0x5555;
}

/// Cortex-M4 system control space (ARMv7-M ARM §B3.2, §B3.3, §B3.4).
pub mod scs {
    use super::Reg;
    /// SysTick control and status (SYST_CSR): ENABLE 0, TICKINT 1, CLKSOURCE 2, COUNTFLAG 16.
    pub const SYST_CSR: Reg = Reg(0xE000_E010);
    /// SysTick reload value (SYST_RVR), 24 bits.
    pub const SYST_RVR: Reg = Reg(0xE000_E014);
    /// SysTick current value (SYST_CVR), counts down.
    pub const SYST_CVR: Reg = Reg(0xE000_E018);
    /// NVIC interrupt set-enable registers (NVIC_ISERn), one bit per IRQ.
    pub const fn nvic_iser(irq: u32) -> Reg {
        Reg(0xE000_E100 + 4 * (irq as usize / 32))
    }
    /// NVIC interrupt priority registers, one byte per IRQ (upper 4 bits used on the STM32F4).
    pub const fn nvic_ipr_word(irq: u32) -> Reg {
        Reg(0xE000_E400 + 4 * (irq as usize / 4))
    }
    /// Application interrupt and reset control (AIRCR): VECTKEY 0x05FA, SYSRESETREQ bit 2.
    pub const AIRCR: Reg = Reg(0xE000_ED0C);
    /// MPU control (MPU_CTRL): ENABLE 0, HFNMIENA 1, PRIVDEFENA 2 (ARMv7-M ARM §B3.5).
    pub const MPU_CTRL: Reg = Reg(0xE000_ED94);
    /// MPU region number (MPU_RNR).
    pub const MPU_RNR: Reg = Reg(0xE000_ED98);
    /// MPU region base address (MPU_RBAR): ADDR [31:5], VALID 4, REGION [3:0].
    pub const MPU_RBAR: Reg = Reg(0xE000_ED9C);
    /// MPU region attributes and size (MPU_RASR): XN 28, AP [26:24], SIZE [5:1], ENABLE 0.
    pub const MPU_RASR: Reg = Reg(0xE000_EDA0);
}
