//! Baseline B2: a chain of sequential sub-predictors (the paper's comparison \[4\],
//! reconstructed; `docs/method.md` §8, B2).

use super::{ConfigError, ControlOutput, ControllerConfig, LoopCore, TrackingController};
use crate::angle::{body_to_world, pose_error, world_to_body, BodyVelocity, Pose};
use crate::observer::ExtendedStateObserver;
use crate::reference::Reference;
use nalgebra::Vector3;

/// Largest number of sub-predictor stages `m`.
pub const MAX_SUB_PREDICTOR_STAGES: usize = 32;

/// Target horizon `h = τ / m` of one stage used by [`SubPredictorDesign::for_delay`] (s).
pub const DEFAULT_STAGE_HORIZON: f32 = 0.1;

/// Default stage gain `K_i` (1/s, every stage and axis).
///
/// One stage's error obeys (for the linear part) `ė_i = −K_i e_i(t − h)`, stable for
/// `K_i h < π/2` and well damped around `K_i h ≈ 0.2–0.5`; with `h ≤ 0.1 s`
/// ([`DEFAULT_STAGE_HORIZON`]) 3 1/s gives `K_i h ≤ 0.3`. The closed-loop test of this module
/// runs it at τ = 0.5 s (m = 5) on the paper's simulation curve.
pub const DEFAULT_STAGE_GAIN: [f32; 3] = [3.0, 3.0, 3.0];

/// Stage count and stage gain of the sub-predictor chain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubPredictorDesign {
    /// Number of stages `m`, `1..=MAX_SUB_PREDICTOR_STAGES`; the delay in samples must be a
    /// multiple of `m` (`τ / (m T_s)` an integer).
    pub stages: usize,
    /// Stage gain `K_i = diag(k_x, k_y, k_ψ)` (1/s, > 0), the same for every stage.
    pub stage_gain: [f32; 3],
}

impl SubPredictorDesign {
    /// The default design for a delay of `delay_samples` at `sample_time` (s): the smallest
    /// `m` dividing the delay with `h = τ / m ≤ DEFAULT_STAGE_HORIZON` (the largest divisor
    /// `≤ MAX_SUB_PREDICTOR_STAGES` if none is small enough; `m = 1` for `τ = 0`), with
    /// [`DEFAULT_STAGE_GAIN`]. At 200 Hz: τ = 0.2 s → m = 2, 0.5 s → 5, 1 s → 10.
    pub fn for_delay(delay_samples: usize, sample_time: f32) -> Self {
        let d = delay_samples;
        let mut stages = 1;
        if d > 0 {
            let mut largest = 1;
            let mut found = None;
            for m in 1..=MAX_SUB_PREDICTOR_STAGES.min(d) {
                if d % m == 0 {
                    largest = m;
                    let h = (d / m) as f64 * f64::from(sample_time);
                    if h <= f64::from(DEFAULT_STAGE_HORIZON) + 1e-9 {
                        found = Some(m);
                        break;
                    }
                }
            }
            stages = found.unwrap_or(largest);
        }
        Self {
            stages,
            stage_gain: DEFAULT_STAGE_GAIN,
        }
    }

    fn validate(&self, delay_samples: usize) -> Result<(), ConfigError> {
        if !(1..=MAX_SUB_PREDICTOR_STAGES).contains(&self.stages) {
            return Err(ConfigError::InvalidStageCount {
                stages: self.stages,
            });
        }
        if delay_samples % self.stages != 0 {
            return Err(ConfigError::StagesDoNotDivideDelay {
                stages: self.stages,
                delay_samples,
            });
        }
        for (axis, &k) in self.stage_gain.iter().enumerate() {
            if !(k.is_finite() && k > 0.0) {
                return Err(ConfigError::InvalidStageGain { axis, value: k });
            }
        }
        Ok(())
    }
}

/// Sequential sub-predictors (baseline B2).
///
/// `m` stages, `h = τ / m` (`n_h = d / m` samples); stage `i` estimates `z_i(t) ≈ ξ(t + i h)`:
///
/// ```text
/// ż_1(t) = R(z_1,ψ) U(t − τ + h)   + K_1 [ξ(t)       − z_1(t − h)]
/// ż_i(t) = R(z_i,ψ) U(t − τ + i h) + K_i [z_(i−1)(t) − z_i(t − h)],   i = 2 … m
/// U(t)   = R(ψ*(t+τ))ᵀ [ξ̇*(t+τ) − K (z_m(t) − ξ*(t+τ))]
/// ```
///
/// (ψ differences in the brackets wrapped), discretised with forward Euler at `T_s`. The chain
/// advances in step 2 of the shared order (see [`crate::controller`]), from `t_(k−1)` to `t_k`
/// with the previous sample's measurement `y_(k−1)` (like the ESO; without a measurement the
/// ESO's estimate `ξ̂(t_(k−1))` takes its place, so the chain runs on the prediction) and the
/// inputs `U_(k−1−d+i n_h)` read from the delay line. Each stage keeps the `n_h` past values it
/// needs for `z_i(t − h)`; all histories share one array of `m n_h = d ≤ N` poses.
///
/// The chain starts (at the first measurement, or at `reset`) with every `z_i` and its history
/// at the initial pose. It has no disturbance estimate: under a persistent disturbance it keeps
/// a steady error. The ESO still runs, for `pose_estimate` and `disturbance_estimate` and as the
/// fallback above; `predicted_disturbance` is zero.
///
/// For `τ = 0` (`n_h = 0`) `z_i(t − h)` is `z_i(t)` and the chain degenerates gracefully into a
/// cascade of first-order pose observers, `ż_1 = R U(t) + K_1 (ξ − z_1)`, tracking the present.
#[derive(Debug, Clone)]
pub struct SubPredictorController<const N: usize> {
    core: LoopCore<N>,
    design: SubPredictorDesign,
    stage_gain: Vector3<f32>,
    /// `n_h = d / m` samples per stage.
    stage_samples: usize,
    /// `z_i(t_k)`, stage `i` at index `i − 1`.
    stages: [Pose; MAX_SUB_PREDICTOR_STAGES],
    /// Stage `i`'s past values at `[(i − 1) n_h, i n_h)`, a ring with the shared `cursor` at the
    /// oldest, `z_i(t_k − h)`.
    history: [Pose; N],
    cursor: usize,
    /// Whether the chain has been initialised.
    ready: bool,
}

impl<const N: usize> SubPredictorController<N> {
    /// Builds the controller with [`SubPredictorDesign::for_delay`].
    pub fn new(config: &ControllerConfig, reference: Reference) -> Result<Self, ConfigError> {
        let design = SubPredictorDesign::for_delay(config.delay_samples, config.sample_time);
        Self::with_design(config, &design, reference)
    }

    /// Builds the controller with an explicit stage count and gain. Errors: those of
    /// [`super::PredictiveAdrc::new`], a stage count outside `1..=MAX_SUB_PREDICTOR_STAGES`, a
    /// delay that is not a multiple of the stage count, a non-positive stage gain.
    pub fn with_design(
        config: &ControllerConfig,
        design: &SubPredictorDesign,
        reference: Reference,
    ) -> Result<Self, ConfigError> {
        if config.delay_estimation.is_some() {
            return Err(ConfigError::EstimationUnsupported(
                super::ControllerKind::SubPredictors,
            ));
        }
        let core = LoopCore::new(config, reference)?;
        design.validate(config.delay_samples)?;
        Ok(Self {
            core,
            design: *design,
            stage_gain: Vector3::from(design.stage_gain),
            stage_samples: config.delay_samples / design.stages,
            stages: [Pose::zeros(); MAX_SUB_PREDICTOR_STAGES],
            history: [Pose::zeros(); N],
            cursor: 0,
            ready: false,
        })
    }

    /// The design in use.
    pub fn design(&self) -> &SubPredictorDesign {
        &self.design
    }

    /// `z_i(t)` for stage `i` in `1..=m` (the estimate of `ξ(t + i h)`), `None` outside.
    pub fn stage_estimate(&self, i: usize) -> Option<Pose> {
        if (1..=self.design.stages).contains(&i) {
            Some(self.stages[i - 1])
        } else {
            None
        }
    }

    /// The observer (read-only).
    pub fn observer(&self) -> &ExtendedStateObserver {
        &self.core.observer
    }

    fn initialize_chain(&mut self, pose: &Pose) {
        self.stages = [*pose; MAX_SUB_PREDICTOR_STAGES];
        self.history = [*pose; N];
        self.cursor = 0;
        self.ready = true;
    }

    /// Advances every stage from `t_(k−1)` to `t_k` (forward Euler); `source` is `ξ(t_(k−1))`.
    fn advance_chain(&mut self, source: &Pose) {
        let m = self.design.stages;
        let nh = self.stage_samples;
        let d = self.core.delay_samples;
        let ts = self.core.sample_time;
        // Descending, so that stage i − 1 still holds z_(i−1)(t_(k−1)) when stage i reads it.
        for i in (1..=m).rev() {
            let idx = i - 1;
            let current = self.stages[idx];
            let slot = idx * nh + self.cursor;
            let delayed = if nh == 0 {
                current
            } else {
                self.history.get(slot).copied().unwrap_or(current)
            };
            let target = if i == 1 {
                *source
            } else {
                self.stages[idx - 1]
            };
            // U_(k−1−d+i n_h): d − i n_h pushes before the newest (U_(k−1)); d − i n_h ≥ 0.
            let input: BodyVelocity = self
                .core
                .commands
                .get(d - i * nh)
                .unwrap_or_else(|_| BodyVelocity::zeros());
            let innovation = pose_error(&target, &delayed);
            let rate =
                body_to_world(current.z, &input) + self.stage_gain.component_mul(&innovation);
            if nh > 0 {
                if let Some(h) = self.history.get_mut(slot) {
                    *h = current;
                }
            }
            self.stages[idx] = current + rate * ts;
        }
        if nh > 0 {
            self.cursor = if self.cursor + 1 == nh {
                0
            } else {
                self.cursor + 1
            };
        }
    }
}

impl<const N: usize> TrackingController for SubPredictorController<N> {
    fn step(&mut self, t: f32, measured: Option<&Pose>) -> ControlOutput {
        let start = self.core.begin(t, measured);
        // (2, continued) The chain: initialise with the observer, advance with it.
        if !self.ready && start.estimated {
            self.initialize_chain(&start.estimate);
        } else if self.ready && start.observer_updated {
            self.advance_chain(&start.previous_pose);
        }
        // (3) The prediction is z_m(t). (4) Control law.
        let ahead = &start.reference_ahead;
        let world = if self.ready {
            let zm = self.stages[self.design.stages - 1];
            ahead.velocity - self.core.gain.component_mul(&pose_error(&zm, &ahead.pose))
        } else {
            ahead.velocity
        };
        let command = world_to_body(ahead.pose.z, &world);
        self.core.finish(&start, command, Vector3::zeros())
    }

    fn reset(&mut self, initial_estimate: &Pose) {
        self.core.reset(initial_estimate);
        self.initialize_chain(initial_estimate);
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;
    use crate::observer::ObserverDesign;

    #[test]
    fn default_stage_counts() {
        assert_eq!(SubPredictorDesign::for_delay(0, TS).stages, 1);
        assert_eq!(SubPredictorDesign::for_delay(40, TS).stages, 2);
        assert_eq!(SubPredictorDesign::for_delay(100, TS).stages, 5);
        assert_eq!(SubPredictorDesign::for_delay(200, TS).stages, 10);
        assert_eq!(SubPredictorDesign::for_delay(7, TS).stages, 1);
        // 2039 is prime: no divisor ≤ 32 but 1.
        assert_eq!(SubPredictorDesign::for_delay(2039, TS).stages, 1);
        assert_eq!(SubPredictorDesign::for_delay(2048, TS).stages, 32);
    }

    #[test]
    fn design_errors() {
        let cfg = config(ObserverDesign::paper_simulation(), 100);
        let r = Reference::paper_simulation();
        let bad = SubPredictorDesign {
            stages: 3,
            stage_gain: DEFAULT_STAGE_GAIN,
        };
        let e = SubPredictorController::<256>::with_design(&cfg, &bad, r).unwrap_err();
        assert_eq!(
            e,
            ConfigError::StagesDoNotDivideDelay {
                stages: 3,
                delay_samples: 100
            }
        );
        assert!(e.to_string().contains("100") && e.to_string().contains('3'));
        let zero = SubPredictorDesign { stages: 0, ..bad };
        assert!(matches!(
            SubPredictorController::<256>::with_design(&cfg, &zero, r),
            Err(ConfigError::InvalidStageCount { stages: 0 })
        ));
        let gain = SubPredictorDesign {
            stages: 5,
            stage_gain: [1.0, -1.0, 1.0],
        };
        assert!(matches!(
            SubPredictorController::<256>::with_design(&cfg, &gain, r),
            Err(ConfigError::InvalidStageGain { axis: 1, .. })
        ));
    }

    #[test]
    fn chain_estimates_the_future_pose() {
        // After the transient, z_m(t) must be the pose the plant reaches τ later (the plant
        // tracks the reference, so that is ξ*(t + τ) up to the tracking error).
        let d = 60;
        let cfg = config(ObserverDesign::paper_simulation(), d);
        let design = SubPredictorDesign {
            stages: 3,
            stage_gain: DEFAULT_STAGE_GAIN,
        };
        let reference = Reference::ellipse(
            0.0,
            0.0,
            0.6,
            0.4,
            0.3,
            0.0,
            crate::reference::Heading::Tangent,
        );
        let mut c = SubPredictorController::<128>::with_design(&cfg, &design, reference).unwrap();
        let r = run(
            &mut c,
            &reference,
            reference.sample(0.0).pose,
            d,
            |_| [0.0; 3],
            40.0,
            10.0,
        );
        assert!(max3(r.tail.peak()) < 5e-3, "{:?}", r.tail.peak());
        assert!(c.stage_estimate(0).is_none() && c.stage_estimate(4).is_none());
        let z3 = c.stage_estimate(3).unwrap();
        let future = reference.sample(40.0 - TS + 0.3).pose;
        assert!(
            pose_error(&z3, &future).abs().max() < 5e-3,
            "{z3:?} vs {future:?}"
        );
    }

    #[test]
    fn last_stage_follows_its_recurrence_with_its_own_value_one_horizon_back() {
        // Oracle, step by step (k ≥ 2 n_h after the chain started): the last stage m obeys
        //   z_m(t_k) = z_m(t_(k−1)) + T_s [R(ψ_m(t_(k−1))) U_(k−1)
        //              + K_m ∘ (z_(m−1)(t_(k−1)) ⊖ z_m(t_(k−1−n_h)))],
        // its input the newest command (m n_h = d) and its innovation against its own value
        // exactly n_h = d / m samples back (the per-stage history ring).
        let d = 60;
        let cfg = config(ObserverDesign::paper_simulation(), d);
        let design = SubPredictorDesign {
            stages: 3,
            stage_gain: DEFAULT_STAGE_GAIN,
        };
        let nh = d / design.stages;
        let reference = Reference::paper_simulation();
        let mut c = SubPredictorController::<128>::with_design(&cfg, &design, reference).unwrap();
        let gain = Vector3::from(DEFAULT_STAGE_GAIN);
        let mut last: std::vec::Vec<Pose> = std::vec::Vec::new();
        let mut before_last: std::vec::Vec<Pose> = std::vec::Vec::new();
        let mut commands: std::vec::Vec<BodyVelocity> = std::vec::Vec::new();
        let mut checked = 0;
        for k in 0..400 {
            let t = k as f32 * TS;
            // Any measured path does: the recurrence does not depend on the plant.
            let measured = Pose::new(0.3 * (0.7 * t).sin(), 0.2 * t, 0.5 * (0.4 * t).cos());
            let out = c.step(t, Some(&measured));
            last.push(c.stage_estimate(3).unwrap());
            before_last.push(c.stage_estimate(2).unwrap());
            commands.push(out.command);
            if k >= 2 * nh + 2 {
                let z = last[k - 1];
                let innovation = pose_error(&before_last[k - 1], &last[k - 1 - nh]);
                let expected = z
                    + (body_to_world(z.z, &commands[k - 1]) + gain.component_mul(&innovation)) * TS;
                let got = last[k];
                assert!(
                    (got - expected).abs().max() <= 1e-6,
                    "step {k}: {got:?} vs {expected:?}"
                );
                checked += 1;
            }
        }
        assert!(checked > 200);
    }

    #[test]
    fn tracks_the_paper_simulation_curve_at_half_a_second() {
        let reference = Reference::paper_simulation();
        let d = 100;
        let mut cfg = config(ObserverDesign::paper_simulation(), d);
        cfg.limits.max_vx = 1.0;
        cfg.limits.max_vy = 1.0;
        let mut c = SubPredictorController::<256>::new(&cfg, reference).unwrap();
        assert_eq!(c.design().stages, 5);
        c.reset(&Vector3::new(0.2, 0.1, 0.0));
        let x0 = Vector3::new(2.0, 0.0, core::f32::consts::FRAC_PI_2);
        let r = run(&mut c, &reference, x0, d, |_| [0.0; 3], 80.0, 40.0);
        std::println!("B2 tail rmse {:?} peak {:?}", r.tail.rmse(), r.tail.peak());
        assert!(max3(r.tail.peak()) < 0.01, "{:?}", r.tail.peak());
    }

    #[test]
    fn zero_delay_degenerates_to_pose_observers() {
        let reference = Reference::paper_experiment();
        let cfg = config(ObserverDesign::paper_experiment(), 0);
        let mut c = SubPredictorController::<4>::new(&cfg, reference).unwrap();
        let r = run(
            &mut c,
            &reference,
            Vector3::new(0.55, 0.061, 0.5),
            0,
            |_| [0.0; 3],
            40.0,
            10.0,
        );
        assert!(max3(r.tail.peak()) < 3e-3, "{:?}", r.tail.peak());
    }

    #[test]
    fn a_stage_horizon_exactly_at_the_default_is_taken() {
        // 4 samples of 0.05 s: m = 2 gives h = 0.1 s, exactly DEFAULT_STAGE_HORIZON (in f64 of
        // the f32 values), so m = 2, not the next divisor 4.
        assert_eq!(SubPredictorDesign::for_delay(4, 0.05).stages, 2);
    }

    #[test]
    fn a_zero_or_negative_stage_gain_is_refused_by_axis() {
        let cfg = config(ObserverDesign::paper_simulation(), 100);
        for (axis, value) in [(0, 0.0), (2, -1.0)] {
            let mut design = SubPredictorDesign::for_delay(100, TS);
            design.stage_gain[axis] = value;
            let e = SubPredictorController::<256>::with_design(
                &cfg,
                &design,
                Reference::paper_simulation(),
            )
            .unwrap_err();
            assert_eq!(e, ConfigError::InvalidStageGain { axis, value });
        }
    }
}
