//! What the motion-capture system delivers to the controller: the true pose plus seeded
//! Gaussian noise, ψ wrapped to (−π, π] as a motion-capture system reports it, and samples
//! that are sometimes lost (the controller then gets `None`).

use serde::{Deserialize, Serialize};

use crate::error::{check_non_negative, SimError};
use crate::rng::{stream, SimRng};

/// Noise and dropout of the pose measurement (TOML table `[measurement]`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeasurementConfig {
    /// Standard deviation of the noise on x and y, m (default 0; VICON: 0.0002).
    pub position_noise: f64,
    /// Standard deviation of the noise on ψ, rad (default 0).
    pub heading_noise: f64,
    /// Probability that a pose sample is lost, in `[0, 1)` (default 0).
    pub dropout_probability: f64,
}

impl MeasurementConfig {
    /// Checks the ranges; errors name `measurement.<field>`.
    pub fn validate(&self) -> Result<(), SimError> {
        check_non_negative("measurement.position_noise", self.position_noise)?;
        check_non_negative("measurement.heading_noise", self.heading_noise)?;
        check_non_negative("measurement.dropout_probability", self.dropout_probability)?;
        if self.dropout_probability >= 1.0 {
            return Err(SimError::invalid(
                "measurement.dropout_probability",
                format!("must be below 1, got {}", self.dropout_probability),
            ));
        }
        Ok(())
    }
}

/// Wraps an angle to (−π, π] (f64 twin of the core's `wrap_angle`, for the plant side).
pub fn wrap_angle(a: f64) -> f64 {
    use core::f64::consts::{PI, TAU};
    if a > -PI && a <= PI {
        return a;
    }
    let r = a.rem_euclid(TAU);
    if r > PI {
        r - TAU
    } else {
        r
    }
}

/// The simulated motion-capture system.
#[derive(Clone, Debug)]
pub struct PoseSensor {
    config: MeasurementConfig,
    noise: SimRng,
    dropout: SimRng,
}

impl PoseSensor {
    /// A sensor with a validated `config`, seeded from the run's `seed`.
    pub fn new(config: &MeasurementConfig, seed: u64) -> Self {
        Self {
            config: config.clone(),
            noise: SimRng::new(seed, stream::MEASUREMENT_NOISE),
            dropout: SimRng::new(seed, stream::DROPOUT),
        }
    }

    /// One sample of the true `pose`: `None` if lost, else the noisy pose with ψ wrapped.
    /// Noise is drawn for every sample, lost or not, so that the dropout setting does not
    /// change the noise sequence.
    pub fn measure(&mut self, pose: &[f64; 3]) -> Option<[f64; 3]> {
        let c = &self.config;
        let mut m = *pose;
        if c.position_noise > 0.0 {
            m[0] += c.position_noise * self.noise.normal();
            m[1] += c.position_noise * self.noise.normal();
        }
        if c.heading_noise > 0.0 {
            m[2] += c.heading_noise * self.noise.normal();
        }
        m[2] = wrap_angle(m[2]);
        if c.dropout_probability > 0.0 && self.dropout.uniform() < c.dropout_probability {
            None
        } else {
            Some(m)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    #[test]
    fn wrap_is_to_minus_pi_pi_closed_above() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert!((wrap_angle(7.0) - (7.0 - 2.0 * PI)).abs() < 1e-15);
        assert!((wrap_angle(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-15);
        for k in -50..50 {
            let w = wrap_angle(k as f64 * 0.37);
            assert!(w > -PI && w <= PI);
        }
    }

    #[test]
    fn noise_has_the_configured_sigma_and_is_seeded() {
        let cfg = MeasurementConfig {
            position_noise: 0.002,
            heading_noise: 0.01,
            dropout_probability: 0.0,
        };
        let mut s = PoseSensor::new(&cfg, 9);
        let truth = [1.0, -2.0, 3.1];
        let n = 50_000;
        let (mut sx, mut sp) = (0.0, 0.0);
        let mut first = Vec::new();
        for i in 0..n {
            let m = s.measure(&truth).unwrap();
            assert!(m[2] > -PI && m[2] <= PI);
            sx += (m[0] - truth[0]).powi(2);
            sp += wrap_angle(m[2] - truth[2]).powi(2);
            if i < 10 {
                first.push(m);
            }
        }
        assert!(((sx / n as f64).sqrt() / 0.002 - 1.0).abs() < 0.02);
        assert!(((sp / n as f64).sqrt() / 0.01 - 1.0).abs() < 0.02);
        let mut again = PoseSensor::new(&cfg, 9);
        let mut other = PoseSensor::new(&cfg, 10);
        let a: Vec<_> = (0..10).map(|_| again.measure(&truth).unwrap()).collect();
        let b: Vec<_> = (0..10).map(|_| other.measure(&truth).unwrap()).collect();
        assert_eq!(a, first);
        assert_ne!(b, first);
    }

    #[test]
    fn dropout_rate_and_noiseless_wrap() {
        let cfg = MeasurementConfig {
            dropout_probability: 0.2,
            ..Default::default()
        };
        let mut s = PoseSensor::new(&cfg, 1);
        let n = 20_000;
        let lost = (0..n)
            .filter(|_| s.measure(&[0.0, 0.0, 4.0]).is_none())
            .count();
        assert!((lost as f64 / n as f64 - 0.2).abs() < 0.01);
        let mut clean = PoseSensor::new(&MeasurementConfig::default(), 1);
        let m = clean.measure(&[0.5, 0.25, 4.0]).unwrap();
        assert_eq!(m[..2], [0.5, 0.25]);
        assert!((m[2] - (4.0 - 2.0 * PI)).abs() < 1e-15);
        let bad = MeasurementConfig {
            dropout_probability: 1.0,
            ..Default::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().field(),
            Some("measurement.dropout_probability")
        );
    }
}
