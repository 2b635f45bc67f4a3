//! Observer gain design (`docs/method.md` §3): the continuous gains from the desired error
//! poles, and the sampled gains of the two discretisations. f64, run once at configuration.
//!
//! # Gains (the paper's equation after Proposition 1)
//!
//! The continuous gains are the coefficients of the desired characteristic polynomial
//!
//! ```text
//! s^(p+1) + l_ξ s^p + l_0 s^(p−1) + … + l_(p−1) = (s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)
//! ```
//!
//! **Pitfall** (`docs/method.md` §3): the paper prints the constant coefficient (422500,
//! 640000) as the gain of the `ξ̂` equation. It is the gain of the *last* extended state; the
//! gain on `ξ̂` is the `s^p` coefficient (275, 84). [`ObserverGains`] is always ordered
//! `[l_ξ, l_0, …, l_(p−1)]`.
//!
//! # Discretisation (`docs/method.md` §3, **decision**)
//!
//! * [`Discretization::Exact`] (default): `x_{k+1} = Φ x_k + Γ v_k + L_d (y_k − C x_k)` with
//!   `Φ = e^{A T} = Σ_{k<n} (A T)^k / k!` (finite: `A` is nilpotent), `Γ = ∫_0^T e^{As} ds B = T e1`
//!   (the input is held over the sample; `A e1 = 0`), and `L_d` placed by Ackermann's formula so
//!   that `eig(Φ − L_d C) = e^{s_k T}` for the continuous poles `s_k`.
//! * [`Discretization::Euler`] (the paper's Simulink observer, forward Euler):
//!   `x_{k+1} = x_k + T (A x_k + B v_k + L_c (y_k − C x_k))`, i.e. transition `I + T A`,
//!   `Γ = T e1`, gains `T L_c`.
//!
//! Both are run by the same loop code ([`super::eso`]): `Φ` is upper-triangular Toeplitz, so
//! only its first row (`n` coefficients) is stored there.

use nalgebra::{SMatrix, SVector};

/// Largest number of extended states `p` per axis (the per-axis observer order is `p + 1 ≤ 7`),
/// defined with the wire format whose configuration carries `p`.
pub use omniadrc_protocol::settings::MAX_EXTENDED_STATES;

/// Largest per-axis observer order `p + 1`.
pub(crate) const MAX_ORDER: usize = MAX_EXTENDED_STATES + 1;

/// Why an observer design or construction was rejected. Each variant names the parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObserverError {
    /// `extended_states` (p) is outside `1..=MAX_EXTENDED_STATES`.
    InvalidExtendedStates {
        /// The rejected value.
        value: usize,
    },
    /// `damping` (ζ) is not a finite number `> 0`.
    InvalidDamping {
        /// The rejected value.
        value: f64,
    },
    /// `natural_frequency` (ω_n, rad/s) is not a finite number `> 0`.
    InvalidNaturalFrequency {
        /// The rejected value.
        value: f64,
    },
    /// `extra_pole` (p_d, rad/s) is not a finite number `> 0`.
    InvalidExtraPole {
        /// The rejected value.
        value: f64,
    },
    /// `sample_time` (T_s, s) is not a finite number `> 0`.
    InvalidSampleTime {
        /// The rejected value.
        value: f64,
    },
    /// The gain computation produced a non-finite number, or a gain does not fit in f32
    /// (the design is numerically unreasonable for this sample time).
    NonFiniteGains,
    /// The oscillator frequency of [`super::OscillatorObserver`] (ω, rad/s) is not finite, > 0
    /// and below the Nyquist frequency `π / T_s`.
    InvalidOscillatorFrequency {
        /// The rejected value.
        value: f64,
    },
}

impl core::fmt::Display for ObserverError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::InvalidExtendedStates { value } => write!(
                f,
                "extended_states (p) must be in 1..={MAX_EXTENDED_STATES}, got {value}"
            ),
            Self::InvalidDamping { value } => {
                write!(f, "damping (zeta) must be finite and > 0, got {value}")
            }
            Self::InvalidNaturalFrequency { value } => write!(
                f,
                "natural_frequency (omega_n) must be finite and > 0 rad/s, got {value}"
            ),
            Self::InvalidExtraPole { value } => write!(
                f,
                "extra_pole (p_d) must be finite and > 0 rad/s, got {value}"
            ),
            Self::InvalidSampleTime { value } => {
                write!(f, "sample_time must be finite and > 0 s, got {value}")
            }
            Self::NonFiniteGains => write!(
                f,
                "observer gains are not finite (or overflow f32) for this design and sample time"
            ),
            Self::InvalidOscillatorFrequency { value } => write!(
                f,
                "predictor oscillator frequency must be finite, > 0 and below pi / sample_time \
                 rad/s, got {value}"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ObserverError {}

/// How the continuous observer is turned into a sampled one (docs/method.md §3, **decision**).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Discretization {
    /// Exact discretisation of the integrator chain (`Φ = e^{AT}`) with the discrete error poles
    /// placed at `e^{s_k T}`. The default.
    #[default]
    Exact,
    /// Forward Euler with the continuous gains (`I + T A`, gains `T L_c`): the paper's
    /// (Simulink) observer, for paper-faithful runs.
    Euler,
}

/// Observer gains of one axis (identical on the three axes), ordered
/// `[l_ξ, l_0, …, l_(p−1)]`: the gain on the pose estimate first, the gain on the last extended
/// state last. Only the first `len = p + 1` entries are meaningful (the rest are zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverGains {
    /// Gains; entries `len..` are zero.
    pub gains: [f64; 7],
    /// Number of valid entries, `p + 1`.
    pub len: usize,
}

impl ObserverGains {
    /// The valid gains, `[l_ξ, l_0, …, l_(p−1)]`.
    pub fn as_slice(&self) -> &[f64] {
        self.gains.get(..self.len).unwrap_or(&self.gains)
    }
}

/// Observer design parameters (docs/method.md §3): the error dynamics of each axis get the poles of
/// `(s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverDesign {
    /// Number of extended states `p` per axis, `1..=MAX_EXTENDED_STATES`. The observer assumes
    /// the disturbance's `p`-th derivative is (close to) zero.
    pub extended_states: usize,
    /// Damping ratio ζ of the dominant pair, `> 0` (ζ < 1 gives a complex pair).
    pub damping: f64,
    /// Natural frequency ω_n of the dominant pair, rad/s, `> 0`.
    pub natural_frequency: f64,
    /// The non-dominant pole p_d (the polynomial has the factor `(s + p_d)^(p−1)`), rad/s, `> 0`.
    pub extra_pole: f64,
}

/// Polynomial with ascending coefficients `c[k]` of `x^k`, degree ≤ `MAX_ORDER`.
#[derive(Debug, Clone, Copy)]
struct Poly {
    c: [f64; MAX_ORDER + 1],
    degree: usize,
}

impl Poly {
    /// The constant polynomial 1.
    fn one() -> Self {
        let mut c = [0.0; MAX_ORDER + 1];
        c[0] = 1.0;
        Self { c, degree: 0 }
    }

    /// Multiplies in place by the monic factor `x^m + f[m−1] x^(m−1) + … + f[0]`, `m = f.len()`.
    /// Does nothing if the product would exceed the maximum degree (never happens by
    /// construction: the observer polynomial has degree `p + 1 ≤ MAX_ORDER`).
    fn mul_monic(&mut self, f: &[f64]) {
        let m = f.len();
        let new_degree = self.degree + m;
        if new_degree > MAX_ORDER {
            return;
        }
        let mut out = [0.0; MAX_ORDER + 1];
        for (i, &a) in self.c.iter().enumerate().take(self.degree + 1) {
            // a x^i · x^m
            out[i + m] += a;
            for (k, &b) in f.iter().enumerate() {
                out[i + k] += a * b;
            }
        }
        self.c = out;
        self.degree = new_degree;
    }
}

impl ObserverDesign {
    /// A validated design. Errors name the first bad parameter.
    pub fn new(
        extended_states: usize,
        damping: f64,
        natural_frequency: f64,
        extra_pole: f64,
    ) -> Result<Self, ObserverError> {
        let design = Self {
            extended_states,
            damping,
            natural_frequency,
            extra_pole,
        };
        design.validate()?;
        Ok(design)
    }

    /// The paper's simulation observer (sec. 4.1): p = 3, ζ = 1.5, ω_n = 5 rad/s, p_d = 130 rad/s.
    /// Gains 275, 20825, 260000, 422500.
    pub fn paper_simulation() -> Self {
        Self {
            extended_states: 3,
            damping: 1.5,
            natural_frequency: 5.0,
            extra_pole: 130.0,
        }
    }

    /// The paper's experiment observer (sec. 4.2): p = 5, ζ = 1, ω_n = 2 rad/s, p_d = 20 rad/s.
    /// Gains 84, 2724, 41920, 297600, 768000, 640000.
    pub fn paper_experiment() -> Self {
        Self {
            extended_states: 5,
            damping: 1.0,
            natural_frequency: 2.0,
            extra_pole: 20.0,
        }
    }

    /// Checks every parameter (p in `1..=MAX_EXTENDED_STATES`, ζ, ω_n, p_d finite and `> 0`).
    pub fn validate(&self) -> Result<(), ObserverError> {
        if !(1..=MAX_EXTENDED_STATES).contains(&self.extended_states) {
            return Err(ObserverError::InvalidExtendedStates {
                value: self.extended_states,
            });
        }
        if !(self.damping.is_finite() && self.damping > 0.0) {
            return Err(ObserverError::InvalidDamping {
                value: self.damping,
            });
        }
        if !(self.natural_frequency.is_finite() && self.natural_frequency > 0.0) {
            return Err(ObserverError::InvalidNaturalFrequency {
                value: self.natural_frequency,
            });
        }
        if !(self.extra_pole.is_finite() && self.extra_pole > 0.0) {
            return Err(ObserverError::InvalidExtraPole {
                value: self.extra_pole,
            });
        }
        Ok(())
    }

    /// Per-axis observer order `p + 1`.
    pub fn order(&self) -> usize {
        self.extended_states + 1
    }

    /// The continuous gains `[l_ξ, l_0, …, l_(p−1)]`: the coefficients `s^p … s^0` of
    /// `(s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)` (docs/method.md §3; for p = 1 just the quadratic).
    /// Errors: invalid design, or non-finite coefficients.
    pub fn continuous_gains(&self) -> Result<ObserverGains, ObserverError> {
        self.validate()?;
        let mut poly = Poly::one();
        let wn = self.natural_frequency;
        poly.mul_monic(&[wn * wn, 2.0 * self.damping * wn]);
        for _ in 1..self.extended_states {
            poly.mul_monic(&[self.extra_pole]);
        }
        gains_from_monic(&poly)
    }

    /// The continuous observer error poles `(re, im)` (rad/s): entries 0 and 1 are the roots of
    /// `s² + 2ζω_n s + ω_n²` (for ζ < 1 the pair `−ζω_n ± iω_n√(1−ζ²)`, imaginary part positive
    /// first; for ζ ≥ 1 two real roots, the slower first), then `−p_d` repeated `p − 1` times.
    /// Only the first `p + 1` entries are valid; the rest are `(0, 0)`.
    pub fn continuous_poles(&self) -> Result<[(f64, f64); 7], ObserverError> {
        self.validate()?;
        let mut poles = [(0.0, 0.0); MAX_ORDER];
        let (z, wn) = (self.damping, self.natural_frequency);
        if z < 1.0 {
            let im = wn * libm::sqrt((1.0 - z) * (1.0 + z));
            poles[0] = (-z * wn, im);
            poles[1] = (-z * wn, -im);
        } else {
            // Fast root by the sum form (no cancellation); slow root from the product ω_n².
            let fast = -wn * (z + libm::sqrt((z - 1.0) * (z + 1.0)));
            poles[0] = (wn * wn / fast, 0.0);
            poles[1] = (fast, 0.0);
        }
        for pole in poles.iter_mut().take(self.order()).skip(2) {
            *pole = (-self.extra_pole, 0.0);
        }
        Ok(poles)
    }

    /// The sampled-observer gains `L` (ordered like [`ObserverGains`]) for the sample time `T`
    /// (s) in `x_{k+1} = Φ x_k + Γ v_k + L (y_k − C x_k)`.
    ///
    /// * `Exact`: `L = L_d` such that `eig(e^{AT} − L_d C) = {e^{s_k T}}`, by Ackermann's formula
    ///   for observers, `L_d = α(Φ) O⁻¹ e_n`, `O = [C; CΦ; …; CΦ^(n−1)]`, `α(z) = Π(z − e^{s_k T})`.
    ///   Computed in the scaled coordinates `x̃_j = T^j x_j`, where `Φ̃ = D Φ D⁻¹` has the entries
    ///   `1/(j−i)!` independent of `T` (well conditioned), with `α` expanded in powers of
    ///   `(z − 1)` around the roots `e^{s_k T} − 1` (computed with `expm1`, so no cancellation even
    ///   for slow poles), and the system `Õ w = e_n` solved by nalgebra's LU decomposition with
    ///   partial pivoting; then `L_j = L̃_j / T^j`.
    /// * `Euler`: `L = T L_c`.
    pub fn discrete_gains(
        &self,
        sample_time: f64,
        discretization: Discretization,
    ) -> Result<ObserverGains, ObserverError> {
        self.validate()?;
        if !(sample_time.is_finite() && sample_time > 0.0) {
            return Err(ObserverError::InvalidSampleTime { value: sample_time });
        }
        match discretization {
            Discretization::Euler => {
                let mut g = self.continuous_gains()?;
                for v in g.gains.iter_mut() {
                    *v *= sample_time;
                }
                check_finite(g)
            }
            Discretization::Exact => self.exact_gains(sample_time),
        }
    }

    fn exact_gains(&self, ts: f64) -> Result<ObserverGains, ObserverError> {
        let n = self.order();
        // β(w) = α(1 + w) = Π (w − w_k), w_k = e^{s_k T} − 1, in real arithmetic.
        let poles = self.continuous_poles()?;
        let mut beta = Poly::one();
        for &(re, im) in poles.iter().take(n) {
            if im > 0.0 {
                // w = e^{aT}(cos bT + i sin bT) − 1; Re accurately as expm1(aT) cos bT − 2 sin²(bT/2).
                let (a, b) = (re * ts, im * ts);
                let half = libm::sin(0.5 * b);
                let w_re = libm::expm1(a) * libm::cos(b) - 2.0 * half * half;
                let w_im = libm::exp(a) * libm::sin(b);
                beta.mul_monic(&[w_re * w_re + w_im * w_im, -2.0 * w_re]);
            } else if im == 0.0 {
                beta.mul_monic(&[-libm::expm1(re * ts)]);
            }
            // im < 0: the conjugate, already included with its partner.
        }

        // Ñ = Φ̃ − I: strictly upper-triangular Toeplitz, entries 1/k! on the k-th superdiagonal.
        let mut inv_fact = [0.0f64; MAX_ORDER];
        let mut f = 1.0;
        for (k, v) in inv_fact.iter_mut().enumerate() {
            if k > 0 {
                f /= k as f64;
            }
            *v = f;
        }
        let mut nil = [[0.0f64; MAX_ORDER]; MAX_ORDER];
        for (i, row) in nil.iter_mut().enumerate().take(n) {
            for (j, v) in row.iter_mut().enumerate().take(n).skip(i + 1) {
                *v = inv_fact[j - i];
            }
        }

        // Observability matrix Õ: row 0 = e1ᵀ, row k = row (k−1) · Φ̃ = row + row · Ñ.
        let mut obs = [[0.0f64; MAX_ORDER]; MAX_ORDER];
        obs[0][0] = 1.0;
        for k in 1..n {
            let prev = obs[k - 1];
            let mut row = prev;
            for (j, v) in row.iter_mut().enumerate().take(n) {
                for (i, &p) in prev.iter().enumerate().take(j) {
                    *v += p * nil[i][j];
                }
            }
            obs[k] = row;
        }

        // Solve Õ w = e_n by nalgebra's LU decomposition with partial pivoting, on the
        // MAX_ORDER × MAX_ORDER matrix whose leading n × n block is Õ and whose trailing block
        // is the identity: the leading part of the solution is Õ⁻¹ e_n, and pivoting never
        // picks a padding row for a leading column (those rows are zero there).
        let padded = Square::from_fn(|i, j| {
            if i < n && j < n {
                obs[i][j]
            } else {
                f64::from(u8::from(i == j))
            }
        });
        let mut rhs = Column::zeros();
        rhs[n - 1] = 1.0;
        let w = padded
            .lu()
            .solve(&rhs)
            .filter(|w| w.iter().all(|v| v.is_finite()))
            .ok_or(ObserverError::NonFiniteGains)?;

        // β(Ñ) by Horner, then L̃ = β(Ñ) w.
        let mut m = [[0.0f64; MAX_ORDER]; MAX_ORDER];
        for d in (0..=beta.degree).rev() {
            // m = m · Ñ + β_d I
            let mut next = [[0.0f64; MAX_ORDER]; MAX_ORDER];
            for i in 0..n {
                for j in 0..n {
                    let mut acc = 0.0;
                    for k in 0..n {
                        acc += m[i][k] * nil[k][j];
                    }
                    next[i][j] = acc;
                }
                next[i][i] += beta.c[d];
            }
            m = next;
        }
        let mut gains = [0.0f64; MAX_ORDER];
        let mut scale = 1.0; // T^j
        for (j, g) in gains.iter_mut().enumerate().take(n) {
            let mut acc = 0.0;
            for k in 0..n {
                acc += m[j][k] * w[k];
            }
            *g = acc / scale;
            scale *= ts;
        }
        check_finite(ObserverGains { gains, len: n })
    }
}

/// A matrix of the gain design (the leading `n × n` block is the problem, `n = p + 1`).
type Square = SMatrix<f64, MAX_ORDER, MAX_ORDER>;
/// A column vector of the gain design.
type Column = SVector<f64, MAX_ORDER>;

/// Reads `[l_ξ, l_0, …, l_(p−1)]` out of a monic polynomial of degree `p + 1`.
fn gains_from_monic(poly: &Poly) -> Result<ObserverGains, ObserverError> {
    let n = poly.degree;
    let mut gains = [0.0; MAX_ORDER];
    for (i, g) in gains.iter_mut().enumerate().take(n) {
        *g = poly.c[n - 1 - i];
    }
    check_finite(ObserverGains { gains, len: n })
}

fn check_finite(g: ObserverGains) -> Result<ObserverGains, ObserverError> {
    if g.gains
        .iter()
        .all(|v| v.is_finite() && v.abs() < f64::from(f32::MAX))
    {
        Ok(g)
    } else {
        Err(ObserverError::NonFiniteGains)
    }
}
