//! Seeded pseudo-random numbers for the simulator: xoshiro256++ seeded through SplitMix64,
//! uniform doubles and Box–Muller normal deviates.
//!
//! Written here (about forty lines) rather than taken from a crate so that a run's random
//! numbers never change with a dependency's version: the same `(seed, stream)` gives the same
//! sequence on every machine and every release.
//!
//! Every random source of a run (measurement noise, dropped samples, delay jitter, each
//! random-walk disturbance term) draws from its own *stream*, a generator seeded from the run
//! seed and a fixed stream number, so adding noise to a scenario does not shift the jitter
//! sequence, and the other way round.

/// One step of SplitMix64 (Steele, Lea, Flood 2014): advances `state` and returns a
/// well-mixed 64-bit value. Used to expand a seed into xoshiro's 256-bit state.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Stream numbers of the random sources of a run (see the module header).
pub(crate) mod stream {
    /// Gaussian noise on the measured pose.
    pub const MEASUREMENT_NOISE: u64 = 1;
    /// Dropped pose samples.
    pub const DROPOUT: u64 = 2;
    /// Per-command plant delay jitter.
    pub const DELAY_JITTER: u64 = 3;
    /// Random-walk disturbance terms: `RANDOM_WALK_BASE + term index`.
    pub const RANDOM_WALK_BASE: u64 = 1000;
}

/// xoshiro256++ 1.0 (Blackman, Vigna 2019) with a cached second Box–Muller deviate.
#[derive(Clone, Debug)]
pub struct SimRng {
    s: [u64; 4],
    spare_normal: Option<f64>,
}

impl SimRng {
    /// Generator for `stream` of the run seeded with `seed`: the state is four SplitMix64
    /// outputs started from `seed ^ (stream · 0xD1B54A32D192ED03)`, never all zero.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut sm = seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
        let s = [
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
        ];
        Self {
            s,
            spare_normal: None,
        }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[0]
            .wrapping_add(self.s[3])
            .rotate_left(23)
            .wrapping_add(self.s[0]);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform double in `[0, 1)` with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal deviate N(0, 1) by the Box–Muller transform
    /// `√(−2 ln u₁) · (cos 2πu₂, sin 2πu₂)`, `u₁ ∈ (0, 1]`; the second value of each pair is
    /// kept for the next call.
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare_normal.take() {
            return z;
        }
        let u1 = 1.0 - self.uniform(); // (0, 1]: ln never sees zero
        let u2 = self.uniform();
        let radius = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (core::f64::consts::TAU * u2).sin_cos();
        self.spare_normal = Some(radius * s);
        radius * c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_sequence_different_seed_or_stream_differs() {
        let mut a = SimRng::new(42, 1);
        let mut b = SimRng::new(42, 1);
        let mut c = SimRng::new(43, 1);
        let mut d = SimRng::new(42, 2);
        let va: Vec<u64> = (0..16).map(|_| a.next_u64()).collect();
        let vb: Vec<u64> = (0..16).map(|_| b.next_u64()).collect();
        let vc: Vec<u64> = (0..16).map(|_| c.next_u64()).collect();
        let vd: Vec<u64> = (0..16).map(|_| d.next_u64()).collect();
        assert_eq!(va, vb);
        assert_ne!(va, vc);
        assert_ne!(va, vd);
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut rng = SimRng::new(7, 0);
        let n = 200_000;
        let (mut su, mut sn, mut sn2) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let u = rng.uniform();
            assert!((0.0..1.0).contains(&u));
            su += u;
            let z = rng.normal();
            sn += z;
            sn2 += z * z;
        }
        let n = n as f64;
        assert!((su / n - 0.5).abs() < 0.005);
        assert!((sn / n).abs() < 0.01);
        assert!((sn2 / n - 1.0).abs() < 0.01);
    }
}
