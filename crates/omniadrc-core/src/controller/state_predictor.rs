//! Baseline B1: model-based pose prediction over the commands in flight (Smith-like / finite
//! spectrum assignment; `docs/method.md` §8, B1).

use super::{ConfigError, ControlOutput, ControllerConfig, LoopCore, TrackingController};
use crate::angle::{integrate_body_velocity, pose_error, world_to_body, BodyVelocity, Pose};
use crate::observer::ExtendedStateObserver;
use crate::reference::Reference;
use nalgebra::Vector3;

/// Integrates the nominal model `ξ̇ = R(ψ) U` from `start` over a sequence of body commands,
/// each held for `sample_time` seconds, oldest first (m, m, rad; ψ continuous).
///
/// This is the discrete form of `ξ̂(t + τ) = ξ̂(t) + ∫_(t−τ)^t R(ψ̂(s)) U(s) ds`, where `ψ̂(s)`
/// is the heading predicted for the moment the command `U(s)` acts. Quadrature: per held
/// sample the heading is integrated first (`ψ_(j+1) = ψ_j + W_j T_s`) and the position with the
/// command rotated along that heading, exactly for a held command
/// ([`integrate_body_velocity`]: `T_s sinc(W_j T_s / 2) R(ψ_j + W_j T_s / 2) [Vx, Vy]`).
pub fn predict_pose(
    start: &Pose,
    commands: impl IntoIterator<Item = BodyVelocity>,
    sample_time: f32,
) -> Pose {
    commands.into_iter().fold(*start, |pose, u| {
        integrate_body_velocity(&pose, &u, sample_time)
    })
}

/// [`predict_pose`] with a heading that also drifts at `heading_rate` (rad/s): each held
/// sample integrates `ξ̇ = R(ψ) [Vx, Vy]`, `ψ̇ = W + heading_rate` exactly
/// ([`integrate_body_velocity`] with the turn rate `W + heading_rate`), so a heading
/// disturbance turns the commands in flight as it will when they act (`heading_rate = 0`:
/// [`predict_pose`]). The position part of the disturbance is not included (world frame,
/// added by the caller).
pub fn predict_pose_turning(
    start: &Pose,
    commands: impl IntoIterator<Item = BodyVelocity>,
    sample_time: f32,
    heading_rate: f32,
) -> Pose {
    commands.into_iter().fold(*start, |pose, u| {
        let turning = BodyVelocity::new(u.x, u.y, u.z + heading_rate);
        integrate_body_velocity(&pose, &turning, sample_time)
    })
}

/// The state-predictor controller (baseline B1).
///
/// Step 3 predicts the pose at `t + τ` from the ESO estimate `ξ̂(t)` over the `d` commands
/// already sent but not yet (fully) applied, `U(t − τ) … U(t − T_s)` ([`predict_pose`]); step 4
/// controls the predicted pose:
///
/// ```text
/// U(t) = R(ψ*(t + τ))ᵀ [ξ̇*(t + τ) − K (ξ̂(t + τ) − ξ*(t + τ))]      (ψ difference wrapped)
/// ```
///
/// No disturbance prediction and no use of `ρ̂0` in the law (docs/method.md §8: disturbances show
/// up as prediction error); the ESO only provides `ξ̂(t)` (and reports `ρ̂0`). Under a constant
/// disturbance `F` the ideal loop settles at the error `F τ + F / K`. Cost: `d` sine/cosine pairs
/// per step.
#[derive(Debug, Clone)]
pub struct StatePredictorController<const N: usize> {
    core: LoopCore<N>,
}

impl<const N: usize> StatePredictorController<N> {
    /// Builds the controller; errors as [`super::PredictiveAdrc::new`].
    pub fn new(config: &ControllerConfig, reference: Reference) -> Result<Self, ConfigError> {
        if config.delay_estimation.is_some() {
            return Err(ConfigError::EstimationUnsupported(
                super::ControllerKind::StatePredictor,
            ));
        }
        Ok(Self {
            core: LoopCore::new(config, reference)?,
        })
    }

    /// The observer (read-only).
    pub fn observer(&self) -> &ExtendedStateObserver {
        &self.core.observer
    }
}

impl<const N: usize> TrackingController for StatePredictorController<N> {
    fn step(&mut self, t: f32, measured: Option<&Pose>) -> ControlOutput {
        let start = self.core.begin(t, measured);
        let ahead = &start.reference_ahead;
        let world = if start.estimated {
            // (3) ξ̂(t + τ) over U_(k−d) … U_(k−1): the d newest entries of the delay line
            // (d ≤ N, checked at configuration, so `recent` cannot fail).
            let in_flight = self.core.commands.recent(self.core.delay_samples);
            let predicted = match in_flight {
                Ok(commands) => predict_pose(&start.estimate, commands, self.core.sample_time),
                Err(_) => start.estimate,
            };
            // (4) Control on the predicted pose.
            let error = pose_error(&predicted, &ahead.pose);
            ahead.velocity - self.core.gain.component_mul(&error)
        } else {
            ahead.velocity
        };
        let command = world_to_body(ahead.pose.z, &world);
        self.core.finish(&start, command, Vector3::zeros())
    }

    fn reset(&mut self, initial_estimate: &Pose) {
        self.core.reset(initial_estimate);
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;
    use crate::observer::ObserverDesign;

    #[test]
    fn prediction_matches_the_plant() {
        let start = Vector3::new(0.1, 0.2, 3.0);
        let cmds = [
            Vector3::new(0.2, 0.0, 1.0),
            Vector3::new(0.0, 0.3, -2.0),
            Vector3::new(0.1, 0.1, 0.0),
        ];
        let p = predict_pose(&start, cmds, 0.1);
        let mut x = start;
        for u in cmds {
            x = integrate_body_velocity(&x, &u, 0.1);
        }
        assert_eq!(p, x);
        assert_eq!(predict_pose(&start, [], 0.1), start);
    }

    #[test]
    fn tracks_with_delay_without_disturbance() {
        let reference = Reference::paper_simulation();
        let d = 100;
        let mut cfg = config(ObserverDesign::paper_simulation(), d);
        cfg.limits.max_vx = 1.0;
        cfg.limits.max_vy = 1.0;
        let mut c = StatePredictorController::<256>::new(&cfg, reference).unwrap();
        let x0 = reference.sample(0.0).pose + Vector3::new(0.05, -0.05, 0.1);
        let r = run(&mut c, &reference, x0, d, |_| [0.0; 3], 60.0, 30.0);
        assert!(max3(r.tail.peak()) < 0.01, "{:?}", r.tail.peak());
    }

    #[test]
    fn constant_disturbance_leaves_the_predicted_steady_error() {
        // Constant reference, F = 0.02 m/s on x, τ = 0.2 s: e → F τ + F / K = 0.004 + 0.0133.
        let reference = Reference::Constant(Vector3::new(0.0, 0.0, 0.0));
        let d = 40;
        let cfg = config(ObserverDesign::paper_experiment(), d);
        let mut c = StatePredictorController::<64>::new(&cfg, reference).unwrap();
        let r = run(
            &mut c,
            &reference,
            Vector3::zeros(),
            d,
            |_| [0.02, 0.0, 0.0],
            30.0,
            5.0,
        );
        let expected = 0.02 * 0.2 + 0.02 / 1.5;
        let e = r.tail.rmse()[0];
        assert!((e - expected).abs() < 1e-3, "{e} vs {expected}");
    }
}
