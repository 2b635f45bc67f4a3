//! The paper's controller: ESO + Taylor disturbance prediction + predicted error feedback
//! (`docs/method.md` §4, §5).

use super::{
    predict_pose_turning, ConfigError, ControlOutput, ControllerConfig, ErrorPrediction, LoopCore,
    TrackingController,
};
use crate::angle::{pose_error, world_to_body, Pose};
use crate::observer::ExtendedStateObserver;
use crate::predictor::DisturbancePredictor;
use crate::reference::Reference;
use nalgebra::Vector3;

/// The proposed predictor-based ADRC (paper sec. 3, `docs/method.md` §5).
///
/// With `τ = d T_s`, in step 3 and 4 of the shared order (see [`crate::controller`]):
///
/// ```text
/// F̂(t + τ)  = ρ̂0 + LPF[Σ_(1≤i<q) ρ̂i(t) τ^i / i!]         (DisturbancePredictor; the
///                                                          paper's: q = p, no filter)
/// U*(t)     = R(ψ*(t + τ))ᵀ ξ̇*(t + τ)                     (nominal feedforward)
/// ε(t)      = ξ̂(t) − ξ*(t)                                 (ψ wrapped)
/// ε(t + τ)  = e^(−K τ) ε(t)                                (per axis; decision of the spec;
///                                                          or over the commands in flight,
///                                                          ErrorPrediction::InFlight)
/// c(t)      = K ε(t + τ) + F̂(t + τ)                        (world frame)
/// U(t)      = U*(t) − R(ψ*(t + τ))ᵀ LPF_ω_c[c](t)          (CommandFilter; ω_c = 0, the
///                                                          paper's: no filter)
/// ```
///
/// then saturation, and `U(t)` enters the delay line; the ESO is fed the applied `U(t − τ)`.
/// `e^(−Kτ)` is computed once, at configuration, in f64.
#[derive(Debug, Clone)]
pub struct PredictiveAdrc<const N: usize> {
    core: LoopCore<N>,
    /// `e^(−k_j τ)` per axis.
    decay: Vector3<f32>,
    /// `F̂(t + τ)` from the extended states ([`ControllerConfig::predictor`]).
    predictor: DisturbancePredictor,
    /// [`ControllerConfig::error_prediction`].
    error_prediction: ErrorPrediction,
    /// The τ (s) `decay` was computed for (estimation: recomputed, in f32, when τ̂ moves).
    decay_delay: f32,
    /// The low-pass on `c(t)` ([`ControllerConfig::command_filter`]).
    filter: CommandFilter,
}

/// First-order low-pass on the feedback part `c = K ε(t + τ) + F̂(t + τ)` of the proposed
/// command (m/s, m/s, rad/s, world frame), `ċ_f = ω_c (c − c_f)`, discretised exactly for an
/// input held over each sample:
///
/// ```text
/// c_f,k = c_f,(k−1) + α (c_k − c_f,(k−1)),    α = 1 − e^(−ω_c T_s)   (computed in f64)
/// ```
///
/// started at the first input (`c_f = c`, no transient) and restarted by
/// [`CommandFilter::reset`]. `ω_c = 0` is no filter ([`CommandFilter::is_active`] false: the
/// controller then computes the paper's law exactly as without this filter, bit for bit).
///
/// Why: the noise of the pose and disturbance estimates reaches the command through `K` and
/// `F̂` and makes it rough (its rate of change, [`crate::metrics::CommandEffort`], is what the
/// tuner penalises) while the tracking needs only the band up to about `K`. With the in-flight
/// error prediction the filter's lag is seen by the loop, since the commands in flight are the
/// filtered ones: the nominal loop `ė = −K e` becomes `s² + ω_c s + K ω_c = 0`, well damped
/// for `ω_c ≥ 4 K` and slower but stable below. Measured on `lab-disturbed` at τ = 0.5 s
/// (`docs/method.md` §5, "A command filter"): at K = 9.7 1/s, ω_c = 50 rad/s cuts the
/// command's rate by 3.4 × at the same error, and at K = 14 1/s ω_c = 100 rad/s lowers the
/// error too (the noise a fast gain passes on is filtered out).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandFilter {
    /// `α = 1 − e^(−ω_c T_s)`, in (0, 1].
    alpha: f32,
    /// `c_f` of the last step; `None` before the first input.
    state: Option<Vector3<f32>>,
}

impl CommandFilter {
    /// The filter of cut-off `cutoff` (ω_c, rad/s, finite and ≥ 0; 0 = none) at the sample
    /// time `sample_time` (s, > 0). Both are checked by [`ControllerConfig::validate`].
    pub fn new(cutoff: f32, sample_time: f32) -> Self {
        let alpha = if cutoff > 0.0 {
            (1.0 - libm::exp(-f64::from(cutoff) * f64::from(sample_time))) as f32
        } else {
            1.0
        };
        Self { alpha, state: None }
    }

    /// False for `ω_c = 0` (no filter).
    pub fn is_active(&self) -> bool {
        self.alpha < 1.0
    }

    /// The filtered value of `input` for this sample (the first input passes unchanged).
    pub fn apply(&mut self, input: &Vector3<f32>) -> Vector3<f32> {
        let out = match self.state {
            Some(previous) => previous + (input - previous) * self.alpha,
            None => *input,
        };
        self.state = Some(out);
        out
    }

    /// Forgets the state: the next input passes unchanged.
    pub fn reset(&mut self) {
        self.state = None;
    }
}

impl<const N: usize> PredictiveAdrc<N> {
    /// Builds the controller; errors if the configuration or the reference is invalid or the
    /// delay exceeds the capacity `N`.
    pub fn new(config: &ControllerConfig, reference: Reference) -> Result<Self, ConfigError> {
        let core = LoopCore::new(config, reference)?;
        let tau = match &core.estimator {
            Some(e) => f64::from(e.estimate()),
            None => f64::from(config.sample_time) * config.delay_samples as f64,
        };
        let decay = Vector3::from(
            config
                .tracking_gain
                .map(|k| libm::exp(-f64::from(k) * tau) as f32),
        );
        let predictor = DisturbancePredictor::new(&config.predictor, config.sample_time)?;
        let mut controller = Self {
            core,
            decay,
            predictor,
            error_prediction: config.error_prediction,
            // NaN: with estimation, the f32 `e^(−K τ̂)` is computed now (as after a reset).
            decay_delay: f32::NAN,
            filter: CommandFilter::new(config.command_filter, config.sample_time),
        };
        controller.follow_delay();
        Ok(controller)
    }

    /// With estimation: `e^(−K τ̂)` for the τ̂ of this step (unchanged τ̂: nothing to do).
    fn follow_delay(&mut self) {
        let tau = self.core.delay;
        if self.core.estimator.is_some() && tau != self.decay_delay {
            let k = &self.core.gain;
            self.decay = Vector3::new(
                libm::expf(-k.x * tau),
                libm::expf(-k.y * tau),
                libm::expf(-k.z * tau),
            );
            self.decay_delay = tau;
        }
    }

    /// The observer (read-only).
    pub fn observer(&self) -> &ExtendedStateObserver {
        &self.core.observer
    }

    /// The delay `τ = d T_s` (s) being compensated.
    pub fn delay(&self) -> f32 {
        self.core.delay
    }
}

impl<const N: usize> TrackingController for PredictiveAdrc<N> {
    fn step(&mut self, t: f32, measured: Option<&Pose>) -> ControlOutput {
        let start = self.core.begin(t, measured);
        self.follow_delay();
        // (3) Prediction: F̂(t + τ).
        let tau = self.core.delay;
        let predicted = if !start.estimated {
            Vector3::zeros()
        } else if let Some(o) = &self.core.oscillator {
            o.predict(tau)
        } else {
            self.predictor.predict(&self.core.observer, tau)
        };
        let ahead = &start.reference_ahead;
        let predicted_error = match self.error_prediction {
            ErrorPrediction::Exponential => {
                let error = LoopCore::<N>::tracking_error(&start);
                Vector3::new(
                    error.x * self.decay.x,
                    error.y * self.decay.y,
                    error.z * self.decay.z,
                )
            }
            ErrorPrediction::InFlight if start.estimated => {
                // ξ̂(t + τ): the nominal model over U_(k−d) … U_(k−1), plus ∫ F̂ over the delay.
                let recent = self.core.commands.recent(self.core.delay_samples);
                let ts = self.core.sample_time;
                // ∫ F̂ over the delay: the oscillator model's exact integral, or the Taylor
                // series' (through its filters).
                let (estimate, drift) = match &self.core.oscillator {
                    Some(o) => (o.pose_estimate(), o.integral(tau)),
                    None => (
                        start.estimate,
                        self.predictor.integral(&self.core.observer, tau),
                    ),
                };
                // The heading's drift turns the commands in flight (at its average rate over
                // τ); the position drift is added in the world frame.
                let rate = if tau > 0.0 { drift.z / tau } else { 0.0 };
                let moved = match recent {
                    Ok(commands) => predict_pose_turning(&estimate, commands, ts, rate),
                    Err(_) => estimate + Vector3::new(0.0, 0.0, drift.z),
                };
                let pose = moved + Vector3::new(drift.x, drift.y, 0.0);
                pose_error(&pose, &ahead.pose)
            }
            ErrorPrediction::InFlight => Vector3::zeros(),
        };
        let world = if self.filter.is_active() && start.estimated {
            // c(t) = K ε(t + τ) + F̂(t + τ), filtered (it starts with the first estimate).
            let k = &self.core.gain;
            let c = Vector3::new(
                k.x * predicted_error.x + predicted.x,
                k.y * predicted_error.y + predicted.y,
                k.z * predicted_error.z + predicted.z,
            );
            ahead.velocity - self.filter.apply(&c)
        } else {
            LoopCore::<N>::feedback(
                &ahead.velocity,
                &self.core.gain,
                &predicted_error,
                &predicted,
            )
        };
        let command = world_to_body(ahead.pose.z, &world);
        self.core.finish(&start, command, predicted)
    }

    fn reset(&mut self, initial_estimate: &Pose) {
        self.core.reset(initial_estimate);
        self.predictor.reset();
        self.filter.reset();
        self.follow_delay();
    }

    fn tell_delay(&mut self, tau: f32) -> bool {
        self.core.tell_delay(tau)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::super::AdrcNoPrediction;
    use super::*;
    use crate::angle::{integrate_body_velocity, pose_error, BodyVelocity};
    use crate::kinematics::VelocityLimits;
    use crate::observer::ObserverDesign;

    #[test]
    fn zero_delay_feedforward_reproduces_the_reference() {
        // No delay, no disturbance, plant starting on the reference, observer initialised
        // there: the command is the feedforward R(ψ*)ᵀ ξ̇* and the plant, integrated exactly
        // over each held sample, stays on the reference. The only error left is the
        // sample-and-hold lag, below |ξ̇*| T_s / 2 (0.63 mm for the experiment curve, 1.1 mm
        // for the simulation curve); a wrong rotation, sign or time shift is far above it.
        for (reference, observer, bound) in [
            (
                Reference::paper_experiment(),
                ObserverDesign::paper_experiment(),
                6.3e-4f32,
            ),
            (
                Reference::paper_simulation(),
                ObserverDesign::paper_simulation(),
                1.1e-3,
            ),
        ] {
            let mut cfg = config(observer, 0);
            cfg.limits = VelocityLimits::unlimited();
            let mut c = PredictiveAdrc::<8>::new(&cfg, reference).unwrap();
            let mut x = reference.sample(0.0).pose;
            let mut worst = 0.0f32;
            let mut worst_ff = 0.0f32;
            for k in 0..(40.0 / TS) as usize {
                let t = k as f32 * TS;
                let out = c.step(t, Some(&x));
                assert_eq!(out.applied, out.command);
                let r = reference.sample(t);
                let ff = world_to_body(r.pose.z, &r.velocity);
                worst_ff = worst_ff.max((out.command - ff).norm());
                x = integrate_body_velocity(&x, &out.applied, TS);
                worst = worst.max(pose_error(&x, &reference.sample(t + TS).pose).abs().max());
            }
            std::println!("zero delay: worst error {worst}, command − feedforward {worst_ff}");
            assert!(worst < bound, "tracking error {worst}");
            // The feedback share of the command stays at the level K · error.
            assert!(
                worst_ff < 3.0 * bound,
                "command departs from the feedforward by {worst_ff}"
            );
        }
    }

    #[test]
    fn delayed_loop_with_constant_disturbance_converges_and_beats_b0() {
        let reference = Reference::paper_experiment();
        let d = 40; // τ = 0.2 s
        let cfg = config(ObserverDesign::paper_experiment(), d);
        let x0 = Vector3::new(0.55, 0.061, core::f32::consts::FRAC_PI_2);
        let f = |_t: f64| [0.05, -0.04, 0.1];
        let mut proposed = PredictiveAdrc::<256>::new(&cfg, reference).unwrap();
        proposed.reset(&Vector3::new(0.5, 0.0, 0.0));
        let p = run(&mut proposed, &reference, x0, d, f, 50.0, 25.0);
        let mut b0 = AdrcNoPrediction::<256>::new(&cfg, reference).unwrap();
        b0.reset(&Vector3::new(0.5, 0.0, 0.0));
        let b = run(&mut b0, &reference, x0, d, f, 50.0, 25.0);
        let (pr, br) = (p.tail.rmse(), b.tail.rmse());
        std::println!("proposed tail RMSE {pr:?} peak {:?}", p.tail.peak());
        std::println!("B0       tail RMSE {br:?} peak {:?}", b.tail.peak());
        assert!(
            max3(p.tail.peak()) < 0.01,
            "proposed does not converge: {:?}",
            p.tail.peak()
        );
        assert!((p.disturbance_estimate - Vector3::new(0.05, -0.04, 0.1)).norm() < 2e-3);
        // ψ* is constant here, so both reject the ψ disturbance; the moving axes show the gap.
        for j in 0..2 {
            assert!(
                br[j] > 5.0 * pr[j],
                "axis {j}: B0 {br:?} vs proposed {pr:?}"
            );
        }
    }

    /// The in-flight law with a slow observer (ω_n = 0.3, p_d = 24 rad/s), K = 4 and F̂ = ρ̂0
    /// (q = 1), delay `d` samples: the oscillator tests' design.
    fn slow_in_flight_config(d: usize) -> ControllerConfig {
        let mut cfg = config(ObserverDesign::new(5, 1.0, 0.3, 24.0).unwrap(), d);
        cfg.tracking_gain = [4.0; 3];
        cfg.error_prediction = ErrorPrediction::InFlight;
        cfg.predictor = crate::predictor::PredictorSettings {
            terms: [1; 3],
            ..crate::predictor::PredictorSettings::taylor()
        };
        cfg
    }

    #[test]
    fn an_oscillator_model_predicts_a_slow_sinusoid_that_q1_cannot() {
        // τ = 1 s, in-flight law, K = 4: a constant plus a slow sinusoid (0.3 rad/s) on every
        // axis, heading included. F̂ = ρ̂0 (q = 1) misses the sinusoid's change over τ; the
        // constant-plus-oscillator model predicts it exactly.
        let reference = Reference::paper_experiment();
        let d = 200;
        let x0 = Vector3::new(0.55, 0.061, core::f32::consts::FRAC_PI_2);
        let w = 0.3f64;
        let f = move |t: f64| {
            let s = (w * t).sin();
            [
                0.02 + 0.03 * s,
                -0.015 + 0.03 * (w * t).cos(),
                0.02 + 0.03 * s,
            ]
        };
        let mut cfg = slow_in_flight_config(d);
        let mut q1 = PredictiveAdrc::<256>::new(&cfg, reference).unwrap();
        let a = run(&mut q1, &reference, x0, d, f, 100.0, 50.0);
        cfg.predictor.oscillator = w as f32;
        let mut osc = PredictiveAdrc::<256>::new(&cfg, reference).unwrap();
        let b = run(&mut osc, &reference, x0, d, f, 100.0, 50.0);
        let (qa, ob) = (a.tail.rmse(), b.tail.rmse());
        std::println!("tail RMSE q = 1 {qa:?}, oscillator {ob:?}");
        for j in 0..2 {
            assert!(ob[j] < 5e-4, "axis {j}: oscillator {ob:?}");
            assert!(
                qa[j] > 5.0 * ob[j],
                "axis {j}: q = 1 {qa:?} vs oscillator {ob:?}"
            );
        }
        // A bad frequency is a configuration error naming it.
        cfg.predictor.oscillator = -1.0;
        let err = PredictiveAdrc::<256>::new(&cfg, reference).unwrap_err();
        assert!(err.to_string().contains("oscillator"), "{err}");
        cfg.predictor.oscillator = 1000.0;
        let err = PredictiveAdrc::<256>::new(&cfg, reference).unwrap_err();
        assert!(err.to_string().contains("oscillator"), "{err}");
    }

    /// The in-flight law under a constant drift, heading included, at τ = 0.5 s: the
    /// disturbance's integral over the delay is added to the predicted pose (a sign error
    /// leaves an offset of 2τF, 2 cm here), and with the oscillator model the heading's drift
    /// turns the commands in flight at its average rate over τ (∫F̂_ψ / τ; at τ ≠ 1 s a
    /// wrong scaling of that rate shows as a position error).
    #[test]
    fn in_flight_law_has_no_offset_under_a_constant_drift() {
        let reference = Reference::paper_experiment();
        let d = 100;
        let x0 = Vector3::new(0.55, 0.061, core::f32::consts::FRAC_PI_2);
        let drift = |_t: f64| [0.02, -0.015, 0.2];
        let mut cfg = slow_in_flight_config(d);
        for oscillator in [0.0f32, 0.3] {
            cfg.predictor.oscillator = oscillator;
            let mut c = PredictiveAdrc::<256>::new(&cfg, reference).unwrap();
            let tail = run(&mut c, &reference, x0, d, drift, 60.0, 20.0)
                .tail
                .rmse();
            std::println!("oscillator {oscillator}: tail RMSE {tail:?}");
            for (j, e) in tail.iter().enumerate().take(2) {
                assert!(*e < 2e-4, "oscillator {oscillator}, axis {j}: {tail:?}");
            }
        }
        // No delay: nothing in flight and no drift to integrate: the commands are finite.
        let mut cfg0 = config(ObserverDesign::new(5, 1.0, 0.3, 24.0).unwrap(), 0);
        cfg0.error_prediction = ErrorPrediction::InFlight;
        cfg0.predictor = cfg.predictor;
        for oscillator in [0.0f32, 0.3] {
            cfg0.predictor.oscillator = oscillator;
            let mut c = PredictiveAdrc::<256>::new(&cfg0, reference).unwrap();
            for k in 0..3 {
                let out = c.step(k as f32 * TS, Some(&x0));
                assert!(
                    out.command.iter().all(|v| v.is_finite()),
                    "{oscillator}: {out:?}"
                );
            }
        }
    }

    #[test]
    fn saturation_limits_hold_and_observer_is_fed_the_applied_command() {
        // A far-away start saturates the command; the plant (driven by the saturated, delayed
        // command) still converges, which it would not if the observer saw the unsaturated one.
        let reference = Reference::paper_experiment();
        let d = 20;
        let mut cfg = config(ObserverDesign::paper_experiment(), d);
        cfg.limits.max_wheel_speed = Some(10.0);
        let mut c = PredictiveAdrc::<256>::new(&cfg, reference).unwrap();
        let r = run(
            &mut c,
            &reference,
            Vector3::new(2.0, -1.5, 2.0),
            d,
            |_| [0.0; 3],
            60.0,
            20.0,
        );
        assert!(r.peak_command[0] <= 0.4 && r.peak_command[1] <= 0.4 && r.peak_command[2] <= 3.5);
        assert!(r.peak_wheel <= 10.0 * (1.0 + 1e-5), "{}", r.peak_wheel);
        assert!(max3(r.all.peak()) > 1.0, "the start must be far away");
        assert!(max3(r.tail.peak()) < 0.01, "{:?}", r.tail.peak());

        // Direct check: with a saturated command, the observer's prediction equals the exact
        // integral of the applied (saturated) command, not of the unsaturated one.
        let mut cfg = config(ObserverDesign::paper_experiment(), 0);
        cfg.limits = VelocityLimits {
            max_vx: 0.1,
            max_vy: 0.1,
            max_w: 0.1,
            max_wheel_speed: None,
        };
        let mut c =
            PredictiveAdrc::<8>::new(&cfg, Reference::Constant(Vector3::new(5.0, 0.0, 0.0)))
                .unwrap();
        let start = Vector3::zeros();
        let out = c.step(0.0, Some(&start));
        assert!(out.command_unsaturated.x > 0.1);
        assert_eq!(out.command, Vector3::new(0.1, 0.0, 0.0));
        let out2 = c.step(TS, None);
        assert!(
            (out2.pose_estimate.x - 0.1 * TS).abs() < 1e-7,
            "{:?}",
            out2.pose_estimate
        );
    }

    #[test]
    fn estimating_controller_learns_the_delay_without_command_jumps() {
        // Plant delay 0.5 s, the controller starts from 0.25 s: it learns the delay, tracks as
        // well as the controller told the delay, and no step of the command is larger than
        // the known-delay run's largest (the horizon moves at most max_rate · T_s per step).
        use crate::delay_estimator::DelayEstimationSettings;
        let reference = Reference::paper_experiment();
        let d = 100;
        let x0 = Vector3::new(0.55, 0.061, core::f32::consts::FRAC_PI_2);
        let f = |t: f64| [0.02 + 0.02 * (0.3 * t).sin(), -0.015, 0.02];
        let known_cfg = config(ObserverDesign::paper_experiment(), d);
        let mut est_cfg = config(ObserverDesign::paper_experiment(), 50);
        est_cfg.delay_estimation = Some(DelayEstimationSettings::new(0.25, 0.05, 1.2));
        let mut known = PredictiveAdrc::<256>::new(&known_cfg, reference).unwrap();
        let mut estimating = PredictiveAdrc::<256>::new(&est_cfg, reference).unwrap();
        assert!((estimating.delay() - 0.25).abs() < 1e-7);
        let k = run(&mut known, &reference, x0, d, f, 60.0, 30.0);
        let e = run_checked(&mut estimating, &reference, x0, d, f, 60.0, 30.0, false);
        std::println!(
            "estimate {} after 60 s; tail RMSE known {:?} estimating {:?}",
            estimating.delay(),
            k.tail.rmse(),
            e.tail.rmse()
        );
        assert!(
            (estimating.delay() - 0.5).abs() <= 2.0 * TS,
            "{}",
            estimating.delay()
        );
        // The probing doublets cost at most their excursion a · T = 2 mm (about 1.2 mm RMS
        // here, where the known-delay loop is at 0.1 mm: no noise, a smooth disturbance).
        for j in 0..2 {
            assert!(
                e.tail.rmse()[j] <= 1.2 * k.tail.rmse()[j] + 2e-3,
                "axis {j}"
            );
        }
        assert!(e.peak_command[0] <= 0.4 && e.peak_command[1] <= 0.4 && e.peak_command[2] <= 3.5);
        // Without estimation nothing changes: the same configuration, bit for bit.
        let mut again = PredictiveAdrc::<256>::new(&known_cfg, reference).unwrap();
        let a = run(&mut again, &reference, x0, d, f, 5.0, 5.0);
        let mut first = PredictiveAdrc::<256>::new(&known_cfg, reference).unwrap();
        let b = run(&mut first, &reference, x0, d, f, 5.0, 5.0);
        assert_eq!(a.all, b.all);
        // Other controllers refuse estimation, naming it.
        let err = super::super::AdrcNoPrediction::<256>::new(&est_cfg, reference).unwrap_err();
        assert!(err.to_string().contains("proposed"), "{err}");
    }

    #[test]
    fn a_told_delay_sets_the_error_decay_of_that_delay() {
        // With a tracking error on every axis, the predicted error e^(−K τ̂) ε(t) shows the
        // decay in use: told 0.3 s, the estimating controller's command is the one of a
        // controller configured for 0.3 s (decay e^(−K·0.3), per axis), not of its 0.2 s guess.
        use crate::delay_estimator::DelayEstimationSettings;
        let reference = Reference::paper_experiment();
        let mut cfg = config(ObserverDesign::paper_experiment(), 40);
        cfg.tracking_gain = [1.0, 2.0, 3.0];
        let mut settings = DelayEstimationSettings::new(0.2, 0.05, 1.2);
        settings.probe_amplitude = 0.0;
        let mut est_cfg = cfg;
        est_cfg.delay_estimation = Some(settings);
        let mut fixed_cfg = cfg;
        fixed_cfg.delay_samples = 60;
        let x = reference.sample(0.0).pose + Vector3::new(0.03, -0.02, 0.1);
        let mut told = PredictiveAdrc::<256>::new(&est_cfg, reference).unwrap();
        let guess = told.clone().step(0.0, Some(&x));
        assert!(told.tell_delay(0.3));
        let a = told.step(0.0, Some(&x));
        let b = PredictiveAdrc::<256>::new(&fixed_cfg, reference)
            .unwrap()
            .step(0.0, Some(&x));
        assert!(
            (a.command_unsaturated - b.command_unsaturated).norm() < 1e-5,
            "{:?} {:?}",
            a.command_unsaturated,
            b.command_unsaturated
        );
        assert!(
            (a.command_unsaturated - guess.command_unsaturated).norm() > 1e-3,
            "the decay changed with the delay"
        );
    }

    #[test]
    fn horizon_changes_keep_the_command_continuous() {
        // Stepping τ̂ through tell_delay is not rate-limited (the oracle); the estimator's own
        // moves are: compare the largest command step of an estimating run with a fixed one.
        use crate::delay_estimator::DelayEstimationSettings;
        let reference = Reference::paper_experiment();
        let mut cfg = config(ObserverDesign::paper_experiment(), 40);
        let mut settings = DelayEstimationSettings::new(0.2, 0.05, 1.2);
        settings.probe_amplitude = 0.0;
        cfg.delay_estimation = Some(settings);
        let mut c = PredictiveAdrc::<256>::new(&cfg, reference).unwrap();
        assert!(c.tell_delay(0.3));
        let mut fixed =
            PredictiveAdrc::<256>::new(&config(ObserverDesign::paper_experiment(), 60), reference)
                .unwrap();
        assert!(!fixed.tell_delay(0.3));
        let x = reference.sample(0.0).pose;
        let a = c.step(0.0, Some(&x));
        let b = fixed.step(0.0, Some(&x));
        assert!((a.delay_estimate - 0.3).abs() < 1e-6);
        assert!((b.delay_estimate - 0.3).abs() < 1e-6);
        assert!(
            (a.command - b.command).norm() < 1e-5,
            "{:?} {:?}",
            a.command,
            b.command
        );
    }

    #[test]
    fn runs_open_loop_without_measurements() {
        let reference = Reference::paper_experiment();
        let cfg = config(ObserverDesign::paper_experiment(), 10);
        let mut c = PredictiveAdrc::<64>::new(&cfg, reference).unwrap();
        // No measurement and no reset: pure feedforward, estimate reported as the reference.
        let out = c.step(0.0, None);
        assert_eq!(out.pose_estimate, reference.sample(0.0).pose);
        let ahead = reference.sample(10.0 * TS);
        let ff = world_to_body(ahead.pose.z, &ahead.velocity);
        assert!((out.command - ff).norm() < 1e-6);
        assert!(!c.observer().is_initialized());
        // A measurement initialises the observer at it.
        let y = Vector3::new(0.4, 0.1, 0.2);
        let out = c.step(TS, Some(&y));
        assert_eq!(out.pose_estimate, y);
        // NaN measurements are ignored (open loop), and the output stays finite.
        for k in 2..100 {
            let out = c.step(k as f32 * TS, Some(&Vector3::new(f32::NAN, 0.0, 0.0)));
            assert!(out.command.iter().all(|v| v.is_finite()));
        }
        assert!((c.delay() - 0.05).abs() < 1e-7);
    }

    /// The paper's law at the first step, computed here in f64 from the reference alone:
    /// `U = R(ψ*(t+τ))ᵀ [ξ̇*(t+τ) − K e^(−Kτ) (ξ̂(t) − ξ*(t))]` with `ξ̂ = y` and `F̂ = 0`.
    /// The same with the command filter: it starts at its first input, so the first command
    /// is the law unfiltered, also when steps without a measurement (pure feedforward, no
    /// filtering) came before it.
    #[test]
    fn first_step_command_is_the_law_by_hand() {
        for cutoff in [0.0f32, 30.0] {
            first_step_command_with_filter(cutoff);
        }
        let mut cfg = config(ObserverDesign::paper_simulation(), 40);
        cfg.limits = VelocityLimits::unlimited();
        let r = Reference::paper_experiment();
        let y = Pose::new(0.55, 0.04, 0.1);
        let mut first = [Vector3::zeros(); 2];
        for (i, cutoff) in [0.0f32, 30.0].into_iter().enumerate() {
            cfg.command_filter = cutoff;
            let mut c = PredictiveAdrc::<256>::new(&cfg, r).unwrap();
            c.step(0.0, None);
            c.step(TS, None);
            first[i] = c.step(2.0 * TS, Some(&y)).command_unsaturated;
        }
        assert!(
            (first[0] - first[1]).norm() < 1e-6,
            "unfiltered {:?} vs filtered {:?}",
            first[0],
            first[1]
        );
    }

    fn first_step_command_with_filter(cutoff: f32) {
        let mut cfg = config(ObserverDesign::paper_simulation(), 40);
        cfg.tracking_gain = [1.5, 0.8, 2.0];
        cfg.limits = VelocityLimits::unlimited();
        cfg.command_filter = cutoff;
        let r = Reference::paper_experiment();
        let mut c = PredictiveAdrc::<256>::new(&cfg, r).unwrap();
        let y = Pose::new(0.55, 0.04, 0.1);
        let out = c.step(0.0, Some(&y));
        let tau = 40.0 * f64::from(TS);
        let now = r.sample(0.0);
        let ahead = r.sample(tau as f32);
        let e = pose_error(&y, &now.pose);
        let mut world = [0.0f64; 3];
        for i in 0..3 {
            let k = f64::from(cfg.tracking_gain[i]);
            world[i] = f64::from(ahead.velocity[i]) - k * (-k * tau).exp() * f64::from(e[i]);
        }
        let psi = f64::from(ahead.pose.z);
        let expected = [
            psi.cos() * world[0] + psi.sin() * world[1],
            -psi.sin() * world[0] + psi.cos() * world[1],
            world[2],
        ];
        for (i, want) in expected.iter().enumerate() {
            assert!(
                (f64::from(out.command_unsaturated[i]) - want).abs() < 1e-5,
                "axis {i}: {} vs {want}",
                out.command_unsaturated[i],
            );
        }
    }

    /// In-flight error prediction: with no measurement yet there is nothing to predict (the
    /// command is the reference's feed-forward); with one, the error term acts.
    #[test]
    fn in_flight_prediction_needs_an_estimate() {
        let mut cfg = config(ObserverDesign::paper_simulation(), 40);
        cfg.error_prediction = ErrorPrediction::InFlight;
        cfg.limits = VelocityLimits::unlimited();
        let r = Reference::paper_experiment();
        let ahead = r.sample(40.0 * TS);
        let feed_forward = crate::angle::world_to_body(ahead.pose.z, &ahead.velocity);
        let mut c = PredictiveAdrc::<256>::new(&cfg, r).unwrap();
        let out = c.step(0.0, None);
        assert!((out.command_unsaturated - feed_forward).norm() < 1e-6);
        let mut c = PredictiveAdrc::<256>::new(&cfg, r).unwrap();
        let out = c.step(0.0, Some(&Pose::new(0.7, 0.2, 0.3)));
        assert!((out.command_unsaturated - feed_forward).norm() > 1e-3);
    }

    /// `CommandFilter` against its equation, in f64: a step from 0 to `v` reaches
    /// `v (1 − e^(−ω_c k T_s))` after k samples; the first input passes; `reset` restarts;
    /// `ω_c = 0` passes every input unchanged.
    #[test]
    fn command_filter_is_the_exact_first_order_low_pass() {
        let w = 20.0f32;
        let mut f = CommandFilter::new(w, TS);
        assert!(f.is_active());
        let zero = Vector3::zeros();
        let v = Vector3::new(0.1f32, -0.2, 0.3);
        assert_eq!(f.apply(&zero), zero);
        for k in 1..=200 {
            let out = f.apply(&v);
            let want = 1.0 - (-f64::from(w) * f64::from(TS) * k as f64).exp();
            for i in 0..3 {
                let expected = f64::from(v[i]) * want;
                assert!(
                    (f64::from(out[i]) - expected).abs() < 1e-6,
                    "step {k} axis {i}: {} vs {expected}",
                    out[i]
                );
            }
        }
        f.reset();
        assert_eq!(f.apply(&(v * 2.0)), v * 2.0);
        let mut none = CommandFilter::new(0.0, TS);
        assert!(!none.is_active());
        for x in [v, zero, -v] {
            assert_eq!(none.apply(&x), x);
        }
        // A bad cut-off is a configuration error naming the field.
        let mut cfg = config(ObserverDesign::paper_simulation(), 40);
        for bad in [-1.0f32, f32::NAN, f32::INFINITY] {
            cfg.command_filter = bad;
            let err = PredictiveAdrc::<256>::new(&cfg, Reference::paper_experiment()).unwrap_err();
            assert!(err.to_string().contains("command filter"), "{err}");
        }
    }

    /// Closed loop with noisy poses (uniform ±0.35 mm, ±3.5 mrad), a constant drift (0.2 rad/s
    /// on the heading), τ = 0.5 s,
    /// the in-flight law with a fast gain (K = 9.4 1/s): the filter (ω_c = 50 rad/s) cuts the
    /// command's rate of change by more than half and the tracking error stays within 10 %.
    #[test]
    fn a_command_filter_smooths_noisy_commands_and_keeps_tracking() {
        let reference = Reference::paper_experiment();
        let d = 100;
        let run_noisy = |cutoff: f32| {
            let mut cfg = slow_in_flight_config(d);
            cfg.tracking_gain = [9.4; 3];
            cfg.command_filter = cutoff;
            let mut c = PredictiveAdrc::<256>::new(&cfg, reference).unwrap();
            let mut x = [0.55f64, 0.061, core::f64::consts::FRAC_PI_2];
            let mut queue: std::collections::VecDeque<BodyVelocity> =
                std::iter::repeat_n(BodyVelocity::zeros(), d).collect();
            let mut seed = 12345u64;
            let mut noise = move || {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((seed >> 33) as f64 / (1u64 << 31) as f64) * 2.0 - 1.0
            };
            let (mut err2, mut rate2, mut heading2, mut n) = (0.0f64, 0.0f64, 0.0f64, 0usize);
            let mut last = BodyVelocity::zeros();
            let steps = 12_000;
            for k in 0..steps {
                let t = k as f32 * TS;
                let y = Pose::new(
                    (x[0] + 3.5e-4 * noise()) as f32,
                    (x[1] + 3.5e-4 * noise()) as f32,
                    (x[2] + 3.5e-3 * noise()) as f32,
                );
                let out = c.step(t, Some(&y));
                queue.push_back(out.command);
                let u = queue.pop_front().unwrap();
                if k >= steps / 2 {
                    let r = reference.sample(t).pose;
                    err2 += (x[0] - f64::from(r.x)).powi(2) + (x[1] - f64::from(r.y)).powi(2);
                    heading2 += (x[2] - f64::from(r.z)).powi(2);
                    let du = (out.command - last) / TS;
                    rate2 += f64::from(du.x * du.x + du.y * du.y);
                    n += 1;
                }
                last = out.command;
                let (s, co) = x[2].sin_cos();
                let (ux, uy, uw) = (f64::from(u.x), f64::from(u.y), f64::from(u.z));
                let ts = f64::from(TS);
                x[0] += (co * ux - s * uy + 0.02) * ts;
                x[1] += (s * ux + co * uy - 0.015) * ts;
                x[2] += (uw + 0.2) * ts;
            }
            let n = n as f64;
            ((err2 / n).sqrt(), (rate2 / n).sqrt(), (heading2 / n).sqrt())
        };
        let (e0, r0, h0) = run_noisy(0.0);
        let (e1, r1, h1) = run_noisy(50.0);
        std::println!(
            "unfiltered: {e0:.2e} m, {h0:.2e} rad, rate {r0:.3} m/s2; \
             filtered: {e1:.2e} m, {h1:.2e} rad, {r1:.3}"
        );
        assert!(
            e0 < 2e-3 && h0 < 1e-2,
            "the unfiltered loop tracks: {e0}, {h0}"
        );
        assert!(r1 < 0.5 * r0, "rate {r1} vs {r0}");
        assert!(e1 < 1.1 * e0, "error {e1} vs {e0}");
        // The heading row of the filtered law (its drift, 0.2 rad/s, is compensated too).
        assert!(h1 < 1.1 * h0, "heading {h1} vs {h0}");
    }
}
