//! The three-axis extended state observer run in the loop (`docs/method.md` §3): f32 state,
//! fixed size, no heap. The model is in the [parent module](super); the gains and the
//! transition come from [`super::design`] (f64, once), stored as f32 for the loop.

use nalgebra::Vector3;

use super::design::{Discretization, ObserverDesign, ObserverError, ObserverGains, MAX_ORDER};
use crate::angle::{body_to_world, wrap_angle, BodyVelocity, Pose};

/// The three-axis extended state observer in the loop (`docs/method.md` §3, paper eq. (7)), f32
/// state, fixed size, no heap. See the [module documentation](super) for the equations.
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

/// The innovation `y − ξ̂` of a measurement against the pose estimate `(x̂, ŷ, ψ̂)` (m, m,
/// rad), its ψ component wrapped to (−π, π] so that ψ̂ stays continuous; zero without a
/// measurement (the observer then runs open loop). Shared by both observers.
#[inline]
pub(crate) fn innovation(estimate: [f32; 3], measured: Option<&Pose>) -> [f32; 3] {
    match measured {
        Some(y) => [
            y.x - estimate[0],
            y.y - estimate[1],
            wrap_angle(y.z - estimate[2]),
        ],
        None => [0.0; 3],
    }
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
        let innovation = innovation(
            [self.state[0][0], self.state[1][0], self.state[2][0]],
            measured,
        );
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
