//! Extended state observer (ESO) of the paper: gain design from (ζ, ω_n, p_d), two
//! discretisations, and the three-axis, allocation-free, f32 observer used in the loop.
//!
//! # Model (method.md §3, paper eq. (7))
//!
//! Per axis `j ∈ {x, y, ψ}` the observer has `n = p + 1` states
//! `x = [ξ̂, ρ̂0, …, ρ̂(p−1)]` (the pose estimate and `p` extended states: the disturbance and
//! its first `p − 1` time derivatives), and the three axes are decoupled:
//!
//! ```text
//! e       = ξ − ξ̂                         (ψ component wrapped to (−π, π])
//! ξ̂̇       = R(ψ̂) U(t − τ) + ρ̂0 + l_ξ e     (paper: ξ̂̇ = R(ψ̂)U(t−τ) + Φ1 ρ̂ + L1 (ξ − ξ̂))
//! ρ̂̇i      = ρ̂(i+1) + l_i e,  i = 0 … p−2   (paper: ρ̂̇ = Φ ρ̂ + L2 (ξ − ξ̂))
//! ρ̂̇(p−1)  = l_(p−1) e
//! ```
//!
//! i.e. `ẋ = A x + B v + L_c (y − C x)` with `A` the shift matrix of the integrator chain
//! (`A[i][i+1] = 1`), `B = e1` (the world-frame input `v = R(ψ̂) U` enters `ξ̂`) and `C = e1ᵀ`.
//!
//! # Gains (method.md §3, the paper's eq. after Proposition 1)
//!
//! The continuous gains are the coefficients of the desired characteristic polynomial
//!
//! ```text
//! s^(p+1) + l_ξ s^p + l_0 s^(p−1) + … + l_(p−1) = (s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)
//! ```
//!
//! **Pitfall** (method.md): the paper prints the constant coefficient (422500, 640000) as the
//! gain of the `ξ̂` equation. It is the gain of the *last* extended state; the gain on `ξ̂` is the
//! `s^p` coefficient (275, 84). [`ObserverGains`] is always ordered
//! `[l_ξ, l_0, …, l_(p−1)]`.
//!
//! # Discretisation (method.md §3, **decision**)
//!
//! * [`Discretization::Exact`] (default): `x_{k+1} = Φ x_k + Γ v_k + L_d (y_k − C x_k)` with
//!   `Φ = e^{A T} = Σ_{k<n} (A T)^k / k!` (finite: `A` is nilpotent), `Γ = ∫_0^T e^{As} ds B = T e1`
//!   (the input is held over the sample; `A e1 = 0`), and `L_d` placed by Ackermann's formula so
//!   that `eig(Φ − L_d C) = e^{s_k T}` for the continuous poles `s_k`.
//! * [`Discretization::Euler`] (the paper's Simulink observer, forward Euler):
//!   `x_{k+1} = x_k + T (A x_k + B v_k + L_c (y_k − C x_k))`, i.e. transition `I + T A`,
//!   `Γ = T e1`, gains `T L_c`.
//!
//! Both are run by the same loop code: `Φ` is upper-triangular Toeplitz, so only its first row
//! (`n` coefficients) is stored.
//!
//! Gain design runs once in f64; the loop runs in f32. Nothing here allocates or panics.

use nalgebra::Vector3;

use crate::angle::{body_to_world, wrap_angle, BodyVelocity, Pose};

/// Largest number of extended states `p` per axis. The per-axis observer order is `p + 1 ≤ 7`.
pub const MAX_EXTENDED_STATES: usize = 6;

/// Largest per-axis observer order `p + 1`.
const MAX_ORDER: usize = MAX_EXTENDED_STATES + 1;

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
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ObserverError {}

/// How the continuous observer is turned into a sampled one (method.md §3, **decision**).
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

/// Observer design parameters (method.md §3): the error dynamics of each axis get the poles of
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
    /// `(s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)` (method.md §3; for p = 1 just the quadratic).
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
    ///   for slow poles), and the system `Õ w = e_n` solved by Gaussian elimination with partial
    ///   pivoting; then `L_j = L̃_j / T^j`.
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

        // Solve Õ w = e_n.
        let mut rhs = [0.0f64; MAX_ORDER];
        rhs[n - 1] = 1.0;
        let w = solve_linear(&mut obs, &mut rhs, n).ok_or(ObserverError::NonFiniteGains)?;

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

/// Solves `a x = b` for the leading `n × n` block by Gaussian elimination with partial
/// pivoting. `None` if the matrix is (numerically) singular or the result is not finite.
fn solve_linear(
    a: &mut [[f64; MAX_ORDER]; MAX_ORDER],
    b: &mut [f64; MAX_ORDER],
    n: usize,
) -> Option<[f64; MAX_ORDER]> {
    let n = n.min(MAX_ORDER);
    for col in 0..n {
        let mut piv = col;
        for r in col + 1..n {
            if a[r][col].abs() > a[piv][col].abs() {
                piv = r;
            }
        }
        if a[piv][col].abs() <= f64::MIN_POSITIVE || !a[piv][col].is_finite() {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let pivot_row = a[col];
        for r in col + 1..n {
            let factor = a[r][col] / pivot_row[col];
            for (v, &p) in a[r].iter_mut().zip(pivot_row.iter()).take(n).skip(col) {
                *v -= factor * p;
            }
            b[r] -= factor * b[col];
        }
    }
    let mut x = [0.0f64; MAX_ORDER];
    for r in (0..n).rev() {
        let mut acc = b[r];
        for c in r + 1..n {
            acc -= a[r][c] * x[c];
        }
        x[r] = acc / a[r][r];
    }
    if x.iter().all(|v| v.is_finite()) {
        Some(x)
    } else {
        None
    }
}

/// The three-axis extended state observer in the loop (method.md §3, paper eq. (7)), f32 state,
/// fixed size, no heap. See the module documentation for the equations.
///
/// Each [`update`](Self::update) advances one sample:
/// `x_{k+1} = Φ x_k + Γ v_k + L (y_k − C x_k)` per axis, with `v_k = R(ψ̂_k) U_k`.
#[derive(Debug, Clone, PartialEq)]
pub struct ExtendedStateObserver {
    design: ObserverDesign,
    discretization: Discretization,
    /// Per-axis order `n = p + 1`.
    order: usize,
    sample_time: f32,
    /// First row of the upper-triangular Toeplitz `Φ` (f32, loop): `Φ[i][j] = transition[j − i]`.
    transition: [f32; MAX_ORDER],
    /// `Γ = input_gain · e1` (s).
    input_gain: f32,
    /// `L` (f32, loop), ordered `[l_ξ, l_0, …]`.
    gains: [f32; MAX_ORDER],
    /// The same in f64, as designed (oracle for tests, reporting).
    transition_f64: [f64; MAX_ORDER],
    gains_f64: ObserverGains,
    /// `state[axis] = [ξ̂, ρ̂0, …, ρ̂(p−1), 0…]`, axes x, y, ψ.
    state: [[f32; MAX_ORDER]; 3],
    initialized: bool,
}

/// Whether the three components of a pose are finite (explicit: cheaper than an iterator).
#[inline]
pub(crate) fn is_finite_pose(y: &Pose) -> bool {
    y.x.is_finite() && y.y.is_finite() && y.z.is_finite()
}

/// One observer step of order `n` (≤ `MAX_ORDER`) on the three axes, in place:
/// `next_i = Σ_(j=i)^(n−1) Φ[j − i] x_j + L_i e` (the sum in increasing `j`), then
/// `next_0 += Γ v`. `Φ` is upper-triangular Toeplitz (first row `phi`); the axes share `Φ`
/// and `L`, so one pass over the triangle serves all three. Entries `n..` are not touched.
fn advance(
    state: &mut [[f32; MAX_ORDER]; 3],
    phi: &[f32; MAX_ORDER],
    gains: &[f32; MAX_ORDER],
    order: usize,
    innovation: &[f32; 3],
    input: &[f32; 3],
) {
    let n = order.min(MAX_ORDER);
    let [sx, sy, sp] = state;
    // In place, in increasing i: next_i reads x_i … x_(n−1), none of which is overwritten yet.
    for i in 0..n {
        let (mut ax, mut ay, mut ap) = (0.0f32, 0.0f32, 0.0f32);
        let terms = phi[..n - i]
            .iter()
            .zip(&sx[i..n])
            .zip(&sy[i..n])
            .zip(&sp[i..n]);
        for (((&c, &x), &y), &p) in terms {
            ax += c * x;
            ay += c * y;
            ap += c * p;
        }
        let g = gains[i];
        sx[i] = ax + g * innovation[0];
        sy[i] = ay + g * innovation[1];
        sp[i] = ap + g * innovation[2];
    }
    sx[0] += input[0];
    sy[0] += input[1];
    sp[0] += input[2];
}

impl ExtendedStateObserver {
    /// Builds the observer for `design` at `sample_time` (s, > 0) with the chosen
    /// discretisation (gain design in f64, stored as f32). The state starts at zero and
    /// uninitialised.
    pub fn new(
        design: &ObserverDesign,
        sample_time: f32,
        discretization: Discretization,
    ) -> Result<Self, ObserverError> {
        let ts = f64::from(sample_time);
        let gains_f64 = design.discrete_gains(ts, discretization)?;
        let n = design.order();
        let mut transition_f64 = [0.0f64; MAX_ORDER];
        match discretization {
            Discretization::Exact => {
                // Φ = e^{AT}: T^k / k! on the k-th superdiagonal.
                let mut c = 1.0;
                for (k, v) in transition_f64.iter_mut().enumerate().take(n) {
                    if k > 0 {
                        c *= ts / k as f64;
                    }
                    *v = c;
                }
            }
            Discretization::Euler => {
                // I + T A.
                transition_f64[0] = 1.0;
                if n > 1 {
                    transition_f64[1] = ts;
                }
            }
        }
        let mut transition = [0.0f32; MAX_ORDER];
        let mut gains = [0.0f32; MAX_ORDER];
        for k in 0..MAX_ORDER {
            transition[k] = transition_f64[k] as f32;
            gains[k] = gains_f64.gains[k] as f32;
        }
        Ok(Self {
            design: *design,
            discretization,
            order: n,
            sample_time,
            transition,
            input_gain: sample_time,
            gains,
            transition_f64,
            gains_f64,
            state: [[0.0; MAX_ORDER]; 3],
            initialized: false,
        })
    }

    /// Sets `ξ̂ = pose` and `ρ̂ = 0` (paper: `ρ̂(0) = 0`) and marks the observer initialised.
    pub fn initialize(&mut self, pose: &Pose) {
        self.state = [[0.0; MAX_ORDER]; 3];
        for (axis, row) in self.state.iter_mut().enumerate() {
            row[0] = pose[axis];
        }
        self.initialized = true;
    }

    /// Zeroes the state and marks the observer uninitialised.
    pub fn reset(&mut self) {
        self.state = [[0.0; MAX_ORDER]; 3];
        self.initialized = false;
    }

    /// Whether [`initialize`](Self::initialize) (or a first measurement) has set the state.
    pub fn is_initialized(&self) -> bool {
        self.initialized
    }

    /// One sample step `x_{k+1} = Φ x_k + Γ v_k + L (y_k − C x_k)` per axis
    /// (the sampled form of paper eq. (7)).
    ///
    /// * `measured`: the pose `y_k = ξ(t_k)` (ψ in any branch: the innovation's ψ component is
    ///   wrapped to (−π, π], so ψ̂ stays continuous). `None` (occlusion, dropped sample) or a
    ///   non-finite component runs the observer open loop for this sample (prediction only).
    /// * `applied`: the body-frame command `U(t − τ)` that the plant receives over this sample
    ///   (after saturation). The world-frame input is `v = R(ψ̂_k) U` with `ψ̂_k` the estimate at
    ///   the start of the step.
    ///
    /// On an uninitialised observer, the first measurement initialises it
    /// (`ξ̂ = y, ρ̂ = 0`) before the step; without a measurement it stays uninitialised and
    /// its state does not move.
    pub fn update(&mut self, measured: Option<&Pose>, applied: &BodyVelocity) {
        let measured = measured.filter(|y| is_finite_pose(y));
        if !self.initialized {
            match measured {
                Some(y) => self.initialize(y),
                None => return,
            }
        }
        // v = R(ψ̂_k) U with ψ̂ at the start of the step.
        let v = body_to_world(self.state[2][0], applied);
        let innovation = match measured {
            Some(y) => [
                y.x - self.state[0][0],
                y.y - self.state[1][0],
                wrap_angle(y.z - self.state[2][0]),
            ],
            None => [0.0; 3],
        };
        let input = [
            self.input_gain * v.x,
            self.input_gain * v.y,
            self.input_gain * v.z,
        ];
        advance(
            &mut self.state,
            &self.transition,
            &self.gains,
            self.order,
            &innovation,
            &input,
        );
    }

    /// The pose estimate `ξ̂ = [x̂, ŷ, ψ̂]` (m, m, rad; ψ̂ continuous, not wrapped).
    pub fn pose_estimate(&self) -> Pose {
        Vector3::new(self.state[0][0], self.state[1][0], self.state[2][0])
    }

    /// The extended state `ρ̂i` (world frame; `ρ̂0` estimates the disturbance F in m/s, m/s,
    /// rad/s, `ρ̂i` its `i`-th time derivative). Zero for `i ≥ p`.
    pub fn extended_state(&self, i: usize) -> Vector3<f32> {
        if i < self.design.extended_states {
            let k = i + 1;
            Vector3::new(self.state[0][k], self.state[1][k], self.state[2][k])
        } else {
            Vector3::zeros()
        }
    }

    /// `[ρ̂0, …, ρ̂(p−1)]` of the three axes (x, y, ψ), for the predictor's scalar loops.
    pub(crate) fn extended_rows(&self) -> [&[f32]; 3] {
        let end = (self.design.extended_states + 1).min(MAX_ORDER);
        let [sx, sy, sp] = &self.state;
        [&sx[1..end], &sy[1..end], &sp[1..end]]
    }

    /// The number of extended states `p`.
    pub fn extended_states(&self) -> usize {
        self.design.extended_states
    }

    /// The sample time `T_s` (s).
    pub fn sample_time(&self) -> f32 {
        self.sample_time
    }

    /// The discretisation in use.
    pub fn discretization(&self) -> Discretization {
        self.discretization
    }

    /// The design the observer was built from.
    pub fn design(&self) -> &ObserverDesign {
        &self.design
    }

    /// The sampled gains `L` in use (f64, as designed; the loop uses them rounded to f32),
    /// ordered `[l_ξ, l_0, …, l_(p−1)]`.
    pub fn gains(&self) -> ObserverGains {
        self.gains_f64
    }

    /// The f64 error transition matrix of one axis, `Φ − L C` (`I + T(A − L_c C)` for Euler),
    /// and its size `p + 1` (entries outside the leading block are zero). The estimation error
    /// obeys `ε_{k+1} = (Φ − L C) ε_k` for a polynomial disturbance of degree `< p` (exact
    /// discretisation). Test oracle target.
    pub fn error_transition(&self) -> ([[f64; 7]; 7], usize) {
        let n = self.order.min(MAX_ORDER);
        let mut m = [[0.0f64; MAX_ORDER]; MAX_ORDER];
        for (i, row) in m.iter_mut().enumerate().take(n) {
            for (j, v) in row.iter_mut().enumerate().take(n).skip(i) {
                *v = self.transition_f64[j - i];
            }
            row[0] -= self.gains_f64.gains[i];
        }
        (m, n)
    }

    /// Overwrites `ρ̂i` (tests of the predictor).
    #[cfg(test)]
    pub(crate) fn set_extended_state(&mut self, i: usize, value: &Vector3<f32>) {
        if i < self.design.extended_states {
            for (axis, row) in self.state.iter_mut().enumerate() {
                row[i + 1] = value[axis];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stability::{characteristic_polynomial, eigenvalues, MAX_CLOSED_LOOP_ORDER};
    use nalgebra::{Complex, ComplexField};
    use proptest::prelude::*;

    type C64 = Complex<f64>;

    /// Designs exercised by the tests: both paper cases, a complex pair (ζ < 1), a critically
    /// damped pair and an overdamped one, slow and fast.
    const DESIGNS: [(f64, f64, f64); 6] = [
        (1.5, 5.0, 130.0),
        (1.0, 2.0, 20.0),
        (0.7, 3.0, 15.0),
        (0.3, 10.0, 40.0),
        (2.0, 1.0, 5.0),
        (0.9, 20.0, 8.0),
    ];

    fn design(p: usize, (z, wn, pd): (f64, f64, f64)) -> ObserverDesign {
        ObserverDesign::new(p, z, wn, pd).unwrap()
    }

    /// The requested poles, as complex numbers, independently of `continuous_poles`.
    fn requested_poles(d: &ObserverDesign) -> ([C64; 7], usize) {
        let (z, wn) = (d.damping, d.natural_frequency);
        // Roots of s² + 2ζω s + ω² by the quadratic formula, in complex arithmetic.
        let disc = C64::new(z * z - 1.0, 0.0).sqrt() * wn;
        let mut out = [C64::new(0.0, 0.0); 7];
        out[0] = C64::new(-z * wn, 0.0) + disc;
        out[1] = C64::new(-z * wn, 0.0) - disc;
        for o in out.iter_mut().take(d.extended_states + 1).skip(2) {
            *o = C64::new(-d.extra_pole, 0.0);
        }
        (out, d.extended_states + 1)
    }

    /// Descending coefficients of Π (x − r_k), complex arithmetic, returned as real parts
    /// (the imaginary parts must vanish for conjugate-closed root sets; checked).
    fn poly_from_roots(roots: &[C64]) -> [f64; 8] {
        let mut c = [C64::new(0.0, 0.0); 8];
        c[0] = C64::new(1.0, 0.0);
        for (k, r) in roots.iter().enumerate() {
            for i in (1..=k + 1).rev() {
                let prev = c[i - 1];
                c[i] -= r * prev;
            }
        }
        let mut out = [0.0; 8];
        for (o, v) in out.iter_mut().zip(c.iter()) {
            assert!(
                v.im.abs() <= 1e-9 * (1.0 + v.re.abs()),
                "imaginary part {v}"
            );
            *o = v.re;
        }
        out
    }

    fn to8(m: &[[f64; 7]; 7]) -> [[f64; MAX_CLOSED_LOOP_ORDER]; MAX_CLOSED_LOOP_ORDER] {
        let mut out = [[0.0; MAX_CLOSED_LOOP_ORDER]; MAX_CLOSED_LOOP_ORDER];
        for (o, r) in out.iter_mut().zip(m.iter()) {
            o[..7].copy_from_slice(r);
        }
        out
    }

    /// Companion matrix A − L_c C of one axis from the continuous gains.
    fn continuous_error_matrix(g: &ObserverGains) -> [[f64; 7]; 7] {
        let mut m = [[0.0; 7]; 7];
        for i in 0..g.len {
            m[i][0] = -g.gains[i];
            if i + 1 < g.len {
                m[i][i + 1] = 1.0;
            }
        }
        m
    }

    /// Eigenvalues of the leading n × n block (balancing + nalgebra's real Schur form).
    fn eig7(m: &[[f64; 7]; 7], n: usize) -> [C64; 7] {
        let e = eigenvalues(&to8(m), n).expect("eigenvalues");
        core::array::from_fn(|k| C64::new(e[k].0, e[k].1))
    }

    #[test]
    fn paper_gain_sets_exactly() {
        let g = ObserverDesign::paper_simulation()
            .continuous_gains()
            .unwrap();
        assert_eq!(g.as_slice(), &[275.0, 20825.0, 260000.0, 422500.0]);
        let g = ObserverDesign::paper_experiment()
            .continuous_gains()
            .unwrap();
        assert_eq!(
            g.as_slice(),
            &[84.0, 2724.0, 41920.0, 297600.0, 768000.0, 640000.0]
        );
        assert_eq!(g.gains[6], 0.0);
    }

    #[test]
    fn p_equal_one_is_the_quadratic() {
        let g = design(1, (0.5, 4.0, 99.0)).continuous_gains().unwrap();
        assert_eq!(g.as_slice(), &[4.0, 16.0]);
    }

    #[test]
    fn invalid_parameters_are_named() {
        assert_eq!(
            ObserverDesign::new(0, 1.0, 1.0, 1.0),
            Err(ObserverError::InvalidExtendedStates { value: 0 })
        );
        assert_eq!(
            ObserverDesign::new(7, 1.0, 1.0, 1.0),
            Err(ObserverError::InvalidExtendedStates { value: 7 })
        );
        assert_eq!(
            ObserverDesign::new(3, 0.0, 1.0, 1.0),
            Err(ObserverError::InvalidDamping { value: 0.0 })
        );
        assert!(matches!(
            ObserverDesign::new(3, f64::NAN, 1.0, 1.0),
            Err(ObserverError::InvalidDamping { .. })
        ));
        assert_eq!(
            ObserverDesign::new(3, 1.0, -2.0, 1.0),
            Err(ObserverError::InvalidNaturalFrequency { value: -2.0 })
        );
        assert_eq!(
            ObserverDesign::new(3, 1.0, 1.0, f64::INFINITY),
            Err(ObserverError::InvalidExtraPole {
                value: f64::INFINITY
            })
        );
        let d = ObserverDesign::paper_simulation();
        assert_eq!(
            d.discrete_gains(0.0, Discretization::Exact),
            Err(ObserverError::InvalidSampleTime { value: 0.0 })
        );
        assert!(matches!(
            ExtendedStateObserver::new(&d, f32::NAN, Discretization::Euler),
            Err(ObserverError::InvalidSampleTime { .. })
        ));
        let bad = ObserverDesign {
            extended_states: 9,
            ..d
        };
        assert!(bad.continuous_gains().is_err());
        assert!(ExtendedStateObserver::new(&bad, 0.005, Discretization::Exact).is_err());
        let msg = format!("{}", ObserverError::InvalidNaturalFrequency { value: -2.0 });
        assert!(msg.contains("natural_frequency"), "{msg}");
        let msg = format!("{}", ObserverError::InvalidExtendedStates { value: 7 });
        assert!(
            msg.contains("extended_states") && msg.contains('7'),
            "{msg}"
        );
        assert_eq!(Discretization::default(), Discretization::Exact);
    }

    #[test]
    fn continuous_poles_are_the_requested_ones() {
        for p in 1..=MAX_EXTENDED_STATES {
            for &params in &DESIGNS {
                let d = design(p, params);
                let poles = d.continuous_poles().unwrap();
                let (want, n) = requested_poles(&d);
                // Same multiset (order: pair first, then p_d).
                for &(re, im) in poles.iter().take(n) {
                    let got = C64::new(re, im);
                    let close = want
                        .iter()
                        .take(n)
                        .any(|w| (got - w).modulus() <= 1e-9 * w.modulus());
                    assert!(close, "p={p} {params:?}: pole {got} not requested");
                }
                for &unused in poles.iter().skip(n) {
                    assert_eq!(unused, (0.0, 0.0));
                }
                if params.0 < 1.0 {
                    assert!(
                        poles[0].1 > 0.0 && poles[1].1 < 0.0,
                        "complex pair expected"
                    );
                }
            }
        }
    }

    #[test]
    fn continuous_error_dynamics_have_the_requested_poles() {
        for p in 1..=MAX_EXTENDED_STATES {
            for &params in &DESIGNS {
                let d = design(p, params);
                let g = d.continuous_gains().unwrap();
                assert_eq!(g.len, p + 1);
                let m = continuous_error_matrix(&g);
                let n = p + 1;
                // det(sI − M) from the matrix (Faddeev–LeVerrier) ...
                let (c, deg) = characteristic_polynomial(&to8(&m), n);
                assert_eq!(deg, n);
                let (want, _) = requested_poles(&d);
                // ... vanishes at each requested pole (relative to the size of its terms).
                for s in want.iter().take(n) {
                    let (mut val, mut scale) = (C64::new(0.0, 0.0), 0.0);
                    for (k, &ck) in c.iter().take(n + 1).enumerate() {
                        let term = s.powi((n - k) as i32) * ck;
                        val += term;
                        scale += term.modulus();
                    }
                    assert!(
                        val.modulus() <= 1e-12 * scale,
                        "p={p} {params:?} s={s}: {val}"
                    );
                }
                // Numerical eigenvalues match the requested poles (repeated poles split by
                // about ε^(1/m), hence the looser tolerance).
                let eig = eig7(&m, n);
                for w in want.iter().take(n) {
                    let best = eig
                        .iter()
                        .take(n)
                        .map(|e| (e - w).modulus())
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        best <= 2e-2 * w.modulus(),
                        "p={p} {params:?}: {w} missing ({best})"
                    );
                }
            }
        }
    }

    #[test]
    fn exact_discretisation_places_poles_at_exp_s_t() {
        for &ts in &[0.005f64, 0.01] {
            for p in 1..=MAX_EXTENDED_STATES {
                for &params in &DESIGNS {
                    let d = design(p, params);
                    let obs =
                        ExtendedStateObserver::new(&d, ts as f32, Discretization::Exact).unwrap();
                    let ts = f64::from(obs.sample_time());
                    let (m, n) = obs.error_transition();
                    assert_eq!(n, p + 1);
                    let (c, _) = characteristic_polynomial(&to8(&m), n);
                    let (s, _) = requested_poles(&d);
                    let mut z = [C64::new(0.0, 0.0); 7];
                    for k in 0..n {
                        z[k] = (s[k] * ts).exp();
                    }
                    let want = poly_from_roots(&z[..n]);
                    for k in 0..=n {
                        assert!(
                            (c[k] - want[k]).abs() <= 1e-8,
                            "T={ts} p={p} {params:?} coeff {k}: {} vs {}",
                            c[k],
                            want[k]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn euler_error_transition_is_identity_plus_t_continuous() {
        for p in 1..=MAX_EXTENDED_STATES {
            for &params in &DESIGNS {
                let d = design(p, params);
                let obs = ExtendedStateObserver::new(&d, 0.005, Discretization::Euler).unwrap();
                let ts = f64::from(obs.sample_time());
                let lc = d.continuous_gains().unwrap();
                let a_lc = continuous_error_matrix(&lc);
                let (m, n) = obs.error_transition();
                assert_eq!(n, p + 1);
                for i in 0..7 {
                    for j in 0..7 {
                        let want = if i < n && j < n {
                            f64::from(u8::from(i == j)) + ts * a_lc[i][j]
                        } else {
                            0.0
                        };
                        assert!(
                            (m[i][j] - want).abs() <= 1e-12 * (1.0 + want.abs()),
                            "p={p} ({i},{j}): {} vs {want}",
                            m[i][j]
                        );
                    }
                }
                let g = obs.gains();
                for k in 0..n {
                    assert!((g.gains[k] - ts * lc.gains[k]).abs() <= 1e-9 * lc.gains[k]);
                }
            }
        }
    }

    #[test]
    fn exact_and_euler_gains_differ_where_they_should() {
        // At T = 0.005 the fast pole p_d = 130 is far from Euler's regime: the exact gains must
        // not simply be T·L_c (guards against a silent fallback).
        let d = ObserverDesign::paper_simulation();
        let e = d.discrete_gains(0.005, Discretization::Exact).unwrap();
        let f = d.discrete_gains(0.005, Discretization::Euler).unwrap();
        assert!((e.gains[0] - f.gains[0]).abs() > 0.05 * f.gains[0]);
        // For a slow design and a tiny step they agree to first order.
        let d = design(2, (1.0, 1.0, 2.0));
        let e = d.discrete_gains(1e-5, Discretization::Exact).unwrap();
        let f = d.discrete_gains(1e-5, Discretization::Euler).unwrap();
        for k in 0..3 {
            assert!((e.gains[k] - f.gains[k]).abs() <= 1e-3 * f.gains[k], "{k}");
        }
    }

    /// Polynomial disturbance `F(t) = Σ a_i t^i` (degree < p) on one axis.
    #[derive(Clone, Copy)]
    struct PolyDisturbance {
        a: [f64; 6],
        len: usize,
    }

    impl PolyDisturbance {
        fn new(p: usize, seed: f64) -> Self {
            let mut a = [0.0; 6];
            let mut f = 1.0;
            for (i, v) in a.iter_mut().enumerate().take(p) {
                if i > 0 {
                    f *= i as f64;
                }
                // Keeps F and its derivatives of order one over a few seconds.
                *v = seed * (if i % 2 == 0 { 1.0 } else { -0.7 }) * 0.6f64.powi(i as i32) / f;
            }
            Self { a, len: p }
        }
        /// d-th derivative at t.
        fn derivative(&self, d: usize, t: f64) -> f64 {
            let mut out = 0.0;
            for i in d..self.len {
                let mut c = self.a[i];
                for k in 0..d {
                    c *= (i - k) as f64;
                }
                out += c * t.powi((i - d) as i32);
            }
            out
        }
        /// ∫_0^t F.
        fn integral(&self, t: f64) -> f64 {
            (0..self.len)
                .map(|i| self.a[i] * t.powi(i as i32 + 1) / (i + 1) as f64)
                .sum()
        }
    }

    /// Result of [`run_polynomial_case`].
    struct CaseResult {
        /// Largest |ρ̂i − F^(i)| over the checked samples and the three axes.
        rho_error: [f64; 6],
        /// Largest |ψ̂ − ψ| (ψ unwrapped) over the checked samples.
        psi_error: f64,
        /// Largest |ξ| component over the run (sets the f32 rounding level).
        pose_max: f64,
    }

    /// Runs the observer against the exactly integrated plant `ξ̇ = R(ψ) U + F(t)` with constant
    /// `U`, in a setting where `R(ψ(t)) U` is constant (`W = 0` and `F_ψ = 0`, or `Vx = Vy = 0`)
    /// so the plant is integrated in closed form. Errors are taken over the last `check` samples.
    #[allow(clippy::too_many_arguments)]
    fn run_polynomial_case(
        d: &ObserverDesign,
        disc: Discretization,
        ts: f32,
        u: [f64; 3],
        psi0: f64,
        f: [PolyDisturbance; 3],
        steps: usize,
        check: usize,
    ) -> CaseResult {
        let mut obs = ExtendedStateObserver::new(d, ts, disc).unwrap();
        let ts = f64::from(ts);
        let (s, c) = psi0.sin_cos();
        let v = if u[2] == 0.0 {
            assert!(f[2].a.iter().all(|&a| a == 0.0), "ψ must stay constant");
            [c * u[0] - s * u[1], s * u[0] + c * u[1], 0.0]
        } else {
            assert!(u[0] == 0.0 && u[1] == 0.0);
            [0.0, 0.0, u[2]]
        };
        let xi0 = [0.2, -0.1, psi0];
        let plant =
            |t: f64| -> [f64; 3] { core::array::from_fn(|j| xi0[j] + v[j] * t + f[j].integral(t)) };
        let applied = Pose::new(u[0] as f32, u[1] as f32, u[2] as f32);
        let mut out = CaseResult {
            rho_error: [0.0; 6],
            psi_error: 0.0,
            pose_max: 0.0,
        };
        for k in 0..steps {
            let t = k as f64 * ts;
            let xi = plant(t);
            out.pose_max = xi.iter().fold(out.pose_max, |m, v| m.max(v.abs()));
            // Measured heading wrapped to (−π, π], as a tracker reports it.
            let y = Pose::new(xi[0] as f32, xi[1] as f32, wrap_angle(xi[2] as f32));
            obs.update(Some(&y), &applied);
            // After the step the estimate refers to t_(k+1).
            let t1 = t + ts;
            if k + check >= steps {
                for (i, e) in out.rho_error.iter_mut().enumerate().take(d.extended_states) {
                    let rho = obs.extended_state(i);
                    for (j, fj) in f.iter().enumerate() {
                        *e = e.max((f64::from(rho[j]) - fj.derivative(i, t1)).abs());
                    }
                }
                let psi_true = plant(t1)[2];
                out.psi_error = out
                    .psi_error
                    .max((f64::from(obs.pose_estimate()[2]) - psi_true).abs());
            }
        }
        out
    }

    /// Test design: dominant pair at 12 rad/s, p_d = 20 rad/s, so 5 s of data suffice and the
    /// fastest pole is `OMEGA`.
    const TEST_DESIGN: (f64, f64, f64) = (0.8, 12.0, 20.0);
    const OMEGA: f64 = 20.0;

    /// The exact observer is exact on this plant, so what is left is f32 rounding: the
    /// measurement and ξ̂ carry a rounding of `ε32 · |ξ|` (ε32 = 6e−8), which reaches ρ̂i
    /// amplified by about `Ω^(i+1)` (the observer bandwidth). Tolerance:
    /// `50 · ε32 · max|ξ| · Ω^(i+1)` (observed: 1–20 times `ε32 · |ξ| · Ω^(i+1)`). A one-sample
    /// misalignment or an Euler-like model error would exceed it for ρ̂0 by an order of magnitude.
    fn f32_tolerance(i: usize, pose_max: f64) -> f64 {
        50.0 * 6e-8 * pose_max * OMEGA.powi(i as i32 + 1)
    }

    #[test]
    fn exact_observer_tracks_polynomial_disturbances() {
        for p in 1..=MAX_EXTENDED_STATES {
            let d = design(p, TEST_DESIGN);
            let f = [
                PolyDisturbance::new(p, 0.3),
                PolyDisturbance::new(p, -0.2),
                PolyDisturbance::new(p, 0.0),
            ];
            // Translation case: ψ fixed, W = 0, F_ψ = 0.
            let r = run_polynomial_case(
                &d,
                Discretization::Exact,
                0.005,
                [0.3, -0.2, 0.0],
                0.7,
                f,
                1000,
                100,
            );
            for (i, &e) in r.rho_error.iter().enumerate().take(p) {
                let tol = f32_tolerance(i, r.pose_max);
                assert!(e <= tol, "p={p} rho{i}: error {e:.3e} > {tol:.3e}");
            }
            // Rotation case: Vx = Vy = 0, W ≠ 0 and a heading disturbance; ψ crosses ±π
            // several times while the measurement stays wrapped.
            let f = [
                PolyDisturbance::new(p, 0.1),
                PolyDisturbance::new(p, 0.2),
                PolyDisturbance::new(p, 0.5),
            ];
            let r = run_polynomial_case(
                &d,
                Discretization::Exact,
                0.005,
                [0.0, 0.0, 1.5],
                3.0,
                f,
                1000,
                100,
            );
            for (i, &e) in r.rho_error.iter().enumerate().take(p) {
                let tol = f32_tolerance(i, r.pose_max);
                assert!(
                    e <= tol,
                    "p={p} rho{i} (rotating): error {e:.3e} > {tol:.3e}"
                );
            }
            assert!(r.pose_max > 8.0, "heading should have crossed ±π");
            let tol = 20.0 * 6e-8 * r.pose_max;
            assert!(r.psi_error < tol, "p={p}: ψ̂ off by {:.3e}", r.psi_error);
        }
    }

    /// Forward Euler is not exact for a time-varying disturbance: the one-step integration error
    /// `∫F − T F(t_k) ≈ T²/2 F' + …` acts as a persistent input to the error dynamics and biases
    /// ρ̂i by about `T · |F^(i+1)| · Ω^i` (observed 0.1–0.7 of that). Tolerance:
    /// `T · max|F^(i+1)| · Ω^i` plus the f32 level. For p = 1 (constant disturbance) Euler is
    /// exact up to f32 rounding; a p-th derivative is zero, so ρ̂(p−1) has the smallest bias.
    #[test]
    fn euler_observer_tracks_polynomial_disturbances_within_bias() {
        let ts = 0.005f32;
        for p in 1..=MAX_EXTENDED_STATES {
            let d = design(p, TEST_DESIGN);
            let f = [
                PolyDisturbance::new(p, 0.3),
                PolyDisturbance::new(p, -0.2),
                PolyDisturbance::new(p, 0.0),
            ];
            let r = run_polynomial_case(
                &d,
                Discretization::Euler,
                ts,
                [0.3, -0.2, 0.0],
                0.7,
                f,
                1000,
                100,
            );
            let t_end = 1000.0 * f64::from(ts);
            for (i, &e) in r.rho_error.iter().enumerate().take(p) {
                // Largest |F^(i+1)| over the run (polynomial: check both ends and a grid).
                let mut next = 0.0f64;
                for fj in &f {
                    for k in 0..=50 {
                        next = next.max(fj.derivative(i + 1, t_end * f64::from(k) / 50.0).abs());
                    }
                }
                let tol =
                    f64::from(ts) * next * OMEGA.powi(i as i32) + f32_tolerance(i, r.pose_max);
                assert!(e <= tol, "p={p} rho{i}: error {e:.3e} > {tol:.3e}");
            }
        }
    }

    #[test]
    fn open_loop_prediction_without_measurement() {
        let d = design(3, TEST_DESIGN);
        let mut obs = ExtendedStateObserver::new(&d, 0.005, Discretization::Exact).unwrap();
        let u = Pose::new(0.2, 0.1, 0.3);
        // Uninitialised + no measurement: nothing moves.
        obs.update(None, &u);
        assert!(!obs.is_initialized());
        assert_eq!(obs.pose_estimate(), Pose::zeros());
        // First measurement initialises (ρ̂ = 0) and then steps.
        let y = Pose::new(1.0, 2.0, 0.5);
        obs.update(Some(&y), &u);
        assert!(obs.is_initialized());
        // Innovation zero on the first step: ξ̂ = y + T R(ψ̂) U, ρ̂ = 0.
        let v = body_to_world(0.5, &u);
        let want = y + v * 0.005;
        assert!((obs.pose_estimate() - want).norm() < 1e-6);
        assert_eq!(obs.extended_state(0), Vector3::zeros());
        // Open loop: ξ̂ += T (R(ψ̂) U + ρ̂0) + …; with ρ̂ = 0 a pure integration of v.
        let before = obs.pose_estimate();
        let psi = before[2];
        obs.update(None, &u);
        let want = before + body_to_world(psi, &u) * 0.005;
        assert!((obs.pose_estimate() - want).norm() < 1e-6);
        // A NaN measurement is treated as missing.
        let before = obs.clone();
        let mut nan_obs = obs.clone();
        obs.update(None, &u);
        nan_obs.update(Some(&Pose::new(f32::NAN, 0.0, 0.0)), &u);
        assert_eq!(obs, nan_obs);
        assert_ne!(obs, before);
        // Reset.
        obs.reset();
        assert!(!obs.is_initialized());
        assert_eq!(obs.pose_estimate(), Pose::zeros());
    }

    #[test]
    fn open_loop_keeps_an_exact_polynomial_estimate() {
        // After convergence on a constant + ramp disturbance (p = 2, exact), 40 samples without
        // measurement (occlusion) keep the estimate on the plant (the model is exact).
        let d = design(2, TEST_DESIGN);
        let mut obs = ExtendedStateObserver::new(&d, 0.005, Discretization::Exact).unwrap();
        let (f0, f1) = (0.2f64, -0.1f64);
        let xi = |t: f64| 1.0 + f0 * t + 0.5 * f1 * t * t;
        let zero = Pose::zeros();
        for k in 0..600 {
            let t = k as f64 * 0.005;
            let y = Pose::new(xi(t) as f32, 0.0, 0.0);
            obs.update(Some(&y), &zero);
        }
        for _ in 600..640 {
            obs.update(None, &zero);
        }
        let t = 640.0 * 0.005;
        assert!((f64::from(obs.pose_estimate()[0]) - xi(t)).abs() < 2e-5);
        assert!((f64::from(obs.extended_state(0)[0]) - (f0 + f1 * t)).abs() < 2e-3);
        assert!((f64::from(obs.extended_state(1)[0]) - f1).abs() < 2e-2);
        assert_eq!(obs.extended_state(2), Vector3::zeros());
    }

    #[test]
    fn heading_innovation_is_wrapped() {
        let d = design(1, TEST_DESIGN);
        let mut obs = ExtendedStateObserver::new(&d, 0.005, Discretization::Exact).unwrap();
        obs.initialize(&Pose::new(0.0, 0.0, 3.1));
        // Measured −3.1 rad is 0.083 rad ahead of 3.1 rad, not 6.2 rad behind.
        obs.update(Some(&Pose::new(0.0, 0.0, -3.1)), &Pose::zeros());
        let psi = obs.pose_estimate()[2];
        assert!(psi > 3.1 && psi < 3.1 + 0.1, "ψ̂ = {psi}");
    }

    /// Similarity `D M D⁻¹`, `D = diag(T^j)`: the same eigenvalues, entries of order one.
    fn scaled(m: &[[f64; 7]; 7], n: usize, ts: f64) -> [[f64; 7]; 7] {
        let mut out = [[0.0; 7]; 7];
        for i in 0..n {
            for j in 0..n {
                out[i][j] = m[i][j] * ts.powi(i as i32) / ts.powi(j as i32);
            }
        }
        out
    }

    proptest! {
        #[test]
        fn random_designs_are_schur_stable(
            p in 1usize..=MAX_EXTENDED_STATES,
            z in 0.1f64..3.0,
            wn in 0.5f64..60.0,
            pd in 2.0f64..300.0,
            ts in 0.001f64..0.02,
            euler in any::<bool>(),
        ) {
            let d = ObserverDesign::new(p, z, wn, pd).unwrap();
            let disc = if euler { Discretization::Euler } else { Discretization::Exact };
            let c = d.continuous_gains().unwrap();
            prop_assert!(c.as_slice().iter().all(|g| g.is_finite() && *g > 0.0));
            let (s, _) = requested_poles(&d);
            let n = d.extended_states + 1;
            // Euler is only stable while every |1 + s_k T| < 1, i.e. T < −2 Re s_k / |s_k|²
            // (T < 2ζ/ω_n for a complex pair, T < 2/p_d for the real poles): keep Euler runs to
            // at most 80 % of that bound (beyond it, Euler is unstable by design).
            let ts = if euler {
                let t_max = s
                    .iter()
                    .take(n)
                    .map(|s| -2.0 * s.re / (s.re * s.re + s.im * s.im))
                    .fold(f64::INFINITY, f64::min);
                ts.min(0.8 * t_max)
            } else {
                ts
            };
            let ts = f64::from(ts as f32);
            // Expected spectral radius: max |e^{s_k T}| (exact) or max |1 + s_k T| (Euler,
            // whose error transition I + T(A − L_c C) has the eigenvalues 1 + s_k T).
            let want = s
                .iter()
                .take(n)
                .map(|s| {
                    if euler {
                        (s * ts + 1.0).modulus()
                    } else {
                        (s * ts).exp().modulus()
                    }
                })
                .fold(0.0, f64::max);
            prop_assert!(want < 1.0);
            let g = d.discrete_gains(ts, disc).unwrap();
            prop_assert!(g.as_slice().iter().all(|v| v.is_finite()));
            let obs = ExtendedStateObserver::new(&d, ts as f32, disc).unwrap();
            prop_assert_eq!(obs.gains(), g);
            let (m, size) = obs.error_transition();
            prop_assert_eq!(size, n);
            let eig = eig7(&scaled(&m, n, ts), n);
            let radius = eig.iter().take(n).map(|e| e.modulus()).fold(0.0, f64::max);
            prop_assert!(radius < 1.0, "spectral radius {radius}");
            // And it is the requested one. (Repeated poles come out split by about ε^(1/m) in
            // relative terms; the tolerance covers that.)
            prop_assert!((radius - want).abs() < 1e-2, "{radius} vs {want}");
        }
    }
}
