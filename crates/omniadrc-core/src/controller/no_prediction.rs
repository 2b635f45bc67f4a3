//! Baseline B0: the paper's ESO with a control law that ignores the delay
//! (`docs/method.md` §8, B0).

use super::{ConfigError, ControlOutput, ControllerConfig, LoopCore, TrackingController};
use crate::angle::{world_to_body, Pose};
use crate::observer::ExtendedStateObserver;
use crate::reference::Reference;
use nalgebra::Vector3;

/// ADRC without prediction (baseline B0): the same ESO as [`super::PredictiveAdrc`], still fed
/// the applied `U(t − τ)`, but the control law acts on the present:
///
/// ```text
/// U(t) = R(ψ*(t))ᵀ [ξ̇*(t) − K ε(t) − ρ̂0(t)],    ε(t) = ξ̂(t) − ξ*(t)  (ψ wrapped)
/// ```
///
/// Ideally its error obeys `ė = −K e(t − τ)`, stable only while `K τ < π/2`: it shows what the
/// prediction buys. `predicted_disturbance` is reported as zero.
#[derive(Debug, Clone)]
pub struct AdrcNoPrediction<const N: usize> {
    core: LoopCore<N>,
}

impl<const N: usize> AdrcNoPrediction<N> {
    /// Builds the controller; errors as [`super::PredictiveAdrc::new`].
    pub fn new(config: &ControllerConfig, reference: Reference) -> Result<Self, ConfigError> {
        if config.delay_estimation.is_some() {
            return Err(ConfigError::EstimationUnsupported(
                super::ControllerKind::NoPrediction,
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

impl<const N: usize> TrackingController for AdrcNoPrediction<N> {
    fn step(&mut self, t: f32, measured: Option<&Pose>) -> ControlOutput {
        let start = self.core.begin(t, measured);
        // (3) No prediction. (4) Control law on the present.
        let now = &start.reference_now;
        let error = LoopCore::<N>::tracking_error(&start);
        let world = LoopCore::<N>::feedback(
            &now.velocity,
            &self.core.gain,
            &error,
            &self.core.observer.extended_state(0),
        );
        let command = world_to_body(now.pose.z, &world);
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
    fn tracks_without_delay_and_rejects_a_constant_disturbance() {
        let reference = Reference::paper_experiment();
        let cfg = config(ObserverDesign::paper_experiment(), 0);
        let mut c = AdrcNoPrediction::<16>::new(&cfg, reference).unwrap();
        let r = run(
            &mut c,
            &reference,
            Vector3::new(0.55, 0.061, 0.3),
            0,
            |_| [0.05, -0.04, 0.1],
            40.0,
            15.0,
        );
        assert!(max3(r.tail.peak()) < 2e-3, "{:?}", r.tail.peak());
    }

    #[test]
    fn too_much_delay_for_its_gain_diverges() {
        // K τ = 1.5 · 1.25 > π/2: the undelayed law loses the trajectory.
        let reference = Reference::paper_experiment();
        let d = 250;
        let cfg = config(ObserverDesign::paper_experiment(), d);
        let mut c = AdrcNoPrediction::<256>::new(&cfg, reference).unwrap();
        let r = run(
            &mut c,
            &reference,
            Vector3::new(0.55, 0.061, 0.3),
            d,
            |_| [0.0; 3],
            60.0,
            20.0,
        );
        assert!(max3(r.tail.rmse()) > 0.05, "{:?}", r.tail.rmse());
    }
}
