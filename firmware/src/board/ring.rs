//! Single-producer single-consumer byte ring between an interrupt handler and the main loop.
//!
//! The link UART's receive interrupt pushes, the main loop pops (and the reverse for
//! transmission). Indices are free-running `u32` counters published with release/acquire
//! ordering; no critical section is needed. The capacity is a power of two.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicU32, Ordering};

/// A fixed-capacity byte ring (`N` a power of two, at most 2³¹).
pub struct ByteRing<const N: usize> {
    buffer: UnsafeCell<[u8; N]>,
    /// Total number of bytes ever pushed (written by the producer only).
    head: AtomicU32,
    /// Total number of bytes ever popped (written by the consumer only).
    tail: AtomicU32,
}

// SAFETY: one producer context writes `head` and the slots in [tail + len, …), one consumer
// context writes `tail` and reads the slots in [tail, head); the atomics order the slot
// accesses. Each ring in this firmware has one producer context and one consumer context at a
// time (the transmit ring's consumer is the USART interrupt, or the main loop with interrupts
// masked).
unsafe impl<const N: usize> Sync for ByteRing<N> {}

impl<const N: usize> ByteRing<N> {
    const MASK: u32 = {
        assert!(N.is_power_of_two() && N <= 1 << 31);
        (N - 1) as u32
    };

    /// An empty ring.
    pub const fn new() -> Self {
        let _ = Self::MASK;
        ByteRing {
            buffer: UnsafeCell::new([0; N]),
            head: AtomicU32::new(0),
            tail: AtomicU32::new(0),
        }
    }

    /// Producer side: appends a byte; `false` (byte dropped) when the ring is full.
    pub fn push(&self, byte: u8) -> bool {
        let head = self.head.load(Ordering::Relaxed);
        let tail = self.tail.load(Ordering::Acquire);
        if head.wrapping_sub(tail) as usize >= N {
            return false;
        }
        // SAFETY: slot `head` is outside [tail, head), so the consumer does not read it.
        unsafe { (*self.buffer.get())[(head & Self::MASK) as usize] = byte };
        self.head.store(head.wrapping_add(1), Ordering::Release);
        true
    }

    /// Consumer side: removes the oldest byte.
    pub fn pop(&self) -> Option<u8> {
        let tail = self.tail.load(Ordering::Relaxed);
        let head = self.head.load(Ordering::Acquire);
        if head == tail {
            return None;
        }
        // SAFETY: slot `tail` is in [tail, head): written by the producer before it published
        // `head` (acquire above), and not rewritten until `tail` moves past it.
        let byte = unsafe { (*self.buffer.get())[(tail & Self::MASK) as usize] };
        self.tail.store(tail.wrapping_add(1), Ordering::Release);
        Some(byte)
    }

    /// Number of bytes waiting (a snapshot).
    pub fn pending(&self) -> usize {
        let head = self.head.load(Ordering::Acquire);
        let tail = self.tail.load(Ordering::Acquire);
        head.wrapping_sub(tail) as usize
    }

    /// Free slots (a snapshot).
    pub fn free(&self) -> usize {
        N - self.pending()
    }
}

impl<const N: usize> Default for ByteRing<N> {
    fn default() -> Self {
        Self::new()
    }
}
