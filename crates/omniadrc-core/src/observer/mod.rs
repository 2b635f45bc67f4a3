//! Extended state observer (ESO) of the paper (`docs/method.md` §3, paper eq. (7)), in two
//! parts:
//!
//! * [`design`]: the gain design from (ζ, ω_n, p_d) and the two discretisations, in f64, run
//!   once at configuration ([`ObserverDesign`], [`ObserverGains`], [`Discretization`]).
//! * [`eso`]: the three-axis, allocation-free, f32 observer run in the loop
//!   ([`ExtendedStateObserver`]).
//!
//! # Model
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
//! The items of both submodules are re-exported here, so `omniadrc_core::observer::X` is the
//! path to use. Nothing here allocates or panics.

pub mod design;
pub mod eso;
pub mod resonant;

pub use design::{
    Discretization, ObserverDesign, ObserverError, ObserverGains, MAX_EXTENDED_STATES,
};
pub use eso::ExtendedStateObserver;
pub use resonant::OscillatorObserver;

pub(crate) use eso::is_finite_pose;

#[cfg(test)]
mod tests;
