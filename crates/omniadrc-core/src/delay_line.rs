//! A fixed-capacity delay line of past commands (`docs/method.md` §5).
//!
//! The command `U(t)` computed now reaches the plant at `t + τ`; the observer must be fed the
//! command the plant receives now, `U(t − τ)`, and the baselines need every command in between
//! (B1 integrates them, B2 reads `U(t − τ + i h)`). [`DelayLine`] is a ring buffer with a
//! compile-time capacity `N`: no heap, and reading beyond the capacity is an error, never a
//! panic. [`delay_samples`] converts a delay in seconds to samples at configuration time and
//! rejects delays the line cannot hold.

use core::fmt;

/// A delay that cannot be represented or read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DelayError {
    /// `get(samples_ago)` with `samples_ago ≥ capacity`.
    BeyondCapacity {
        /// The requested age (samples).
        samples_ago: usize,
        /// The capacity `N` of the line (samples).
        capacity: usize,
    },
    /// A delay (s) that is negative or not finite.
    InvalidDelay(f32),
    /// A sample time (s) that is not finite and > 0.
    InvalidSampleTime(f32),
    /// The delay, in samples, is longer than the line holds.
    DelayTooLong {
        /// The requested delay (samples).
        delay_samples: usize,
        /// The capacity of the delay line (samples).
        capacity: usize,
    },
}

impl fmt::Display for DelayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BeyondCapacity {
                samples_ago,
                capacity,
            } => write!(
                f,
                "delay line read {samples_ago} samples ago, but it holds only {capacity} samples"
            ),
            Self::InvalidDelay(tau) => {
                write!(f, "delay must be finite and >= 0 s, got {tau}")
            }
            Self::InvalidSampleTime(ts) => {
                write!(f, "sample time must be finite and > 0 s, got {ts}")
            }
            Self::DelayTooLong {
                delay_samples,
                capacity,
            } => write!(
                f,
                "delay of {delay_samples} samples is longer than the delay-line capacity of \
                 {capacity} samples"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for DelayError {}

/// Ring buffer of the last `N` values pushed (`N ≥ 1`, checked at compile time).
///
/// `get(0)` is the newest value, `get(N − 1)` the oldest still held. A new line is filled with
/// `fill`, so it reads as if `fill` had been pushed forever (the commands before the start are
/// zero in the controllers).
#[derive(Debug, Clone)]
pub struct DelayLine<T: Copy, const N: usize> {
    buffer: [T; N],
    /// Index of the newest value.
    head: usize,
}

impl<T: Copy, const N: usize> DelayLine<T, N> {
    /// The capacity `N` (samples).
    pub const CAPACITY: usize = N;

    const NON_EMPTY: () = assert!(N > 0, "a DelayLine needs a capacity N >= 1");

    /// A line whose every slot holds `fill`.
    pub fn new(fill: T) -> Self {
        #[allow(clippy::let_unit_value)]
        let () = Self::NON_EMPTY;
        Self {
            buffer: [fill; N],
            head: 0,
        }
    }

    /// Appends `value` as the newest sample; the oldest one (`N` samples ago) is dropped.
    pub fn push(&mut self, value: T) {
        self.head = if self.head + 1 == N { 0 } else { self.head + 1 };
        self.buffer[self.head] = value;
    }

    /// The value pushed `samples_ago` pushes before the newest (0 = newest).
    ///
    /// Errors with [`DelayError::BeyondCapacity`] if `samples_ago ≥ N`.
    pub fn get(&self, samples_ago: usize) -> Result<T, DelayError> {
        if samples_ago >= N {
            return Err(DelayError::BeyondCapacity {
                samples_ago,
                capacity: N,
            });
        }
        Ok(self.buffer[self.index(samples_ago)])
    }

    /// Overwrites every slot with `value` (as if `value` had been pushed `N` times).
    pub fn fill(&mut self, value: T) {
        self.buffer = [value; N];
    }

    /// The last `count` values, oldest first, newest last (`count ≤ N`, else
    /// [`DelayError::BeyondCapacity`]). `recent(0)` is empty.
    pub fn recent(&self, count: usize) -> Result<Recent<'_, T, N>, DelayError> {
        if count > N {
            return Err(DelayError::BeyondCapacity {
                samples_ago: count - 1,
                capacity: N,
            });
        }
        Ok(Recent {
            line: self,
            remaining: count,
        })
    }

    fn index(&self, samples_ago: usize) -> usize {
        // samples_ago < N here, so head + N − samples_ago does not underflow.
        (self.head + N - samples_ago) % N
    }
}

/// Iterator over the last `count` values of a [`DelayLine`], oldest to newest
/// (see [`DelayLine::recent`]).
#[derive(Debug, Clone)]
pub struct Recent<'a, T: Copy, const N: usize> {
    line: &'a DelayLine<T, N>,
    remaining: usize,
}

impl<T: Copy, const N: usize> Iterator for Recent<'_, T, N> {
    type Item = T;

    fn next(&mut self) -> Option<T> {
        if self.remaining == 0 {
            return None;
        }
        self.remaining -= 1;
        Some(self.line.buffer[self.line.index(self.remaining)])
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        (self.remaining, Some(self.remaining))
    }
}

impl<T: Copy, const N: usize> ExactSizeIterator for Recent<'_, T, N> {}

/// The delay `τ` (s) in samples of `T_s` (s): `round(τ / T_s)`, half away from zero.
///
/// The division runs in f64 (configuration time), so `0.2 / 0.005` gives exactly 40 even though
/// neither number is exact in binary. A delay that is not a multiple of `T_s` is rounded to the
/// nearest multiple; callers that care should check `d · T_s` against `τ`. Errors: `τ` negative
/// or not finite ([`DelayError::InvalidDelay`]), `T_s` not finite and > 0
/// ([`DelayError::InvalidSampleTime`]), and `d > capacity` ([`DelayError::DelayTooLong`]: the
/// controllers of this crate hold delays of up to `capacity` samples in a line of that capacity).
pub fn delay_samples(tau: f32, sample_time: f32, capacity: usize) -> Result<usize, DelayError> {
    if !(tau.is_finite() && tau >= 0.0) {
        return Err(DelayError::InvalidDelay(tau));
    }
    if !(sample_time.is_finite() && sample_time > 0.0) {
        return Err(DelayError::InvalidSampleTime(sample_time));
    }
    let ratio = libm::round(tau as f64 / sample_time as f64);
    if ratio > capacity as f64 {
        return Err(DelayError::DelayTooLong {
            delay_samples: if ratio >= usize::MAX as f64 {
                usize::MAX
            } else {
                ratio as usize
            },
            capacity,
        });
    }
    Ok(ratio as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::VecDeque;

    #[test]
    fn returns_value_pushed_d_samples_ago() {
        let mut line: DelayLine<i32, 8> = DelayLine::new(-1);
        assert_eq!(DelayLine::<i32, 8>::CAPACITY, 8);
        for d in 0..8 {
            assert_eq!(line.get(d), Ok(-1));
        }
        for k in 0..30 {
            line.push(k);
            for d in 0..8usize {
                let expected = if (k as usize) >= d { k - d as i32 } else { -1 };
                assert_eq!(line.get(d), Ok(expected), "k={k} d={d}");
            }
        }
        assert_eq!(
            line.get(8),
            Err(DelayError::BeyondCapacity {
                samples_ago: 8,
                capacity: 8
            })
        );
        line.fill(7);
        assert!((0..8).all(|d| line.get(d) == Ok(7)));
    }

    #[test]
    fn recent_is_oldest_first() {
        let mut line: DelayLine<u32, 5> = DelayLine::new(0);
        for k in 1..=7 {
            line.push(k);
        }
        let v: Vec<u32> = line.recent(3).unwrap().collect();
        assert_eq!(v, vec![5, 6, 7]);
        let all: Vec<u32> = line.recent(5).unwrap().collect();
        assert_eq!(all, vec![3, 4, 5, 6, 7]);
        assert_eq!(line.recent(0).unwrap().count(), 0);
        assert_eq!(line.recent(3).unwrap().len(), 3);
        assert!(line.recent(6).is_err());
    }

    #[test]
    fn delay_samples_rounds_and_checks() {
        assert_eq!(delay_samples(0.2, 0.005, 256), Ok(40));
        assert_eq!(delay_samples(0.5, 0.005, 2048), Ok(100));
        assert_eq!(delay_samples(0.0, 0.005, 1), Ok(0));
        assert_eq!(delay_samples(0.0124, 0.005, 10), Ok(2));
        assert_eq!(delay_samples(0.0126, 0.005, 10), Ok(3));
        assert_eq!(delay_samples(1.28, 0.005, 256), Ok(256));
        assert_eq!(
            delay_samples(1.3, 0.005, 256),
            Err(DelayError::DelayTooLong {
                delay_samples: 260,
                capacity: 256
            })
        );
        let msg = delay_samples(1.3, 0.005, 256).unwrap_err().to_string();
        assert!(msg.contains("260") && msg.contains("256"), "{msg}");
        assert_eq!(
            delay_samples(-0.1, 0.005, 10),
            Err(DelayError::InvalidDelay(-0.1))
        );
        assert!(matches!(
            delay_samples(f32::NAN, 0.005, 10),
            Err(DelayError::InvalidDelay(_))
        ));
        assert_eq!(
            delay_samples(0.1, 0.0, 10),
            Err(DelayError::InvalidSampleTime(0.0))
        );
        assert!(matches!(
            delay_samples(1.0e30, 1.0e-30, 10),
            Err(DelayError::DelayTooLong { .. })
        ));
    }

    proptest! {
        #[test]
        fn matches_vecdeque_model(ops in proptest::collection::vec(0u16..1000, 0..200)) {
            const N: usize = 13;
            let mut line: DelayLine<u16, N> = DelayLine::new(9999);
            let mut model: VecDeque<u16> = std::iter::repeat_n(9999, N).collect();
            for v in ops {
                line.push(v);
                model.push_front(v);
                model.truncate(N);
                for (d, expected) in model.iter().enumerate() {
                    prop_assert_eq!(line.get(d).unwrap(), *expected);
                }
                prop_assert!(line.get(N).is_err());
                let k = (v as usize) % (N + 1);
                let got: Vec<u16> = line.recent(k).unwrap().collect();
                let want: Vec<u16> = model.iter().take(k).rev().copied().collect();
                prop_assert_eq!(got, want);
            }
        }
    }
}
