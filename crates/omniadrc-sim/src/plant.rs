//! The robot as the simulator integrates it: `ξ̇ = R(ψ) U(t − τ_plant) + F(t)` in f64.
//!
//! Between two control samples the plant is integrated with classical fourth-order
//! Runge–Kutta on `substeps` equal sub-steps. The applied command is piecewise constant (zero
//! order hold): it changes only when a command arrives through the [`CommandChannel`], and a
//! sub-step in which a command arrives is split at the arrival time, so the input switch is
//! integrated exactly. `F(t)` is evaluated at the RK4 stage times.

use crate::delay::{CommandChannel, ARRIVAL_TOLERANCE};
use crate::disturbance::DisturbanceField;

/// State of the simulated robot: the true pose `ξ = [x, y, ψ]` (m, m, rad; ψ continuous,
/// not wrapped).
#[derive(Clone, Debug, PartialEq)]
pub struct Plant {
    pose: [f64; 3],
    /// `(sin ψ, cos ψ)` of the current pose (refreshed exactly at every control period).
    sin_cos: (f64, f64),
    /// The last small angle δ given to the series and its `(sin δ, cos δ)`.
    cache: (f64, (f64, f64)),
    /// The last `F(t)` evaluated, `(t, F)`: a sub-step starts where the previous one ended.
    last_disturbance: (f64, [f64; 3]),
}

/// `R(ψ) u + F` for body velocity `u`, given `(sin ψ, cos ψ)`.
#[inline]
fn pose_rate((s, c): (f64, f64), u: &[f64; 3], f: &[f64; 3]) -> [f64; 3] {
    [
        c * u[0] - s * u[1] + f[0],
        s * u[0] + c * u[1] + f[1],
        u[2] + f[2],
    ]
}

/// Below this |δ| (rad) [`small_sin_cos`] uses its series.
const SERIES_LIMIT: f64 = 0.1;

/// `(sin δ, cos δ)`: Taylor series through δ⁹ / δ¹⁰ for `|δ| < 0.1` (truncation below
/// 3·10⁻¹⁸ relative, under f64 rounding), `f64::sin_cos` otherwise.
#[inline]
fn small_sin_cos(d: f64) -> (f64, f64) {
    if d.abs() >= SERIES_LIMIT {
        return d.sin_cos();
    }
    let d2 = d * d;
    let sin = d
        * (1.0
            + d2 * (-1.0 / 6.0
                + d2 * (1.0 / 120.0 + d2 * (-1.0 / 5040.0 + d2 * (1.0 / 362_880.0)))));
    let cos = 1.0
        + d2 * (-0.5
            + d2 * (1.0 / 24.0
                + d2 * (-1.0 / 720.0 + d2 * (1.0 / 40_320.0 + d2 * (-1.0 / 3_628_800.0)))));
    (sin, cos)
}

/// `(sin(ψ + δ), cos(ψ + δ))` from `(sin ψ, cos ψ)` and `(sin δ, cos δ)` (addition theorem).
#[inline]
fn rotate((s, c): (f64, f64), (sd, cd): (f64, f64)) -> (f64, f64) {
    (s * cd + c * sd, c * cd - s * sd)
}

impl Plant {
    /// A robot at `pose`.
    pub fn new(pose: [f64; 3]) -> Self {
        Self {
            pose,
            sin_cos: pose[2].sin_cos(),
            cache: (0.0, (0.0, 1.0)),
            last_disturbance: (f64::NAN, [0.0; 3]),
        }
    }

    /// `(sin δ, cos δ)` for a small δ, remembering the last one (with a constant turn rate
    /// every sub-step of a period uses the same δ).
    #[inline]
    fn small(&mut self, d: f64) -> (f64, f64) {
        if d != self.cache.0 {
            self.cache = (d, small_sin_cos(d));
        }
        self.cache.1
    }

    /// The true pose.
    pub fn pose(&self) -> [f64; 3] {
        self.pose
    }

    /// One RK4 step of length `h` from time `t` with the body command `u` held.
    ///
    /// `ψ` of the RK4 stages differs from `ψ` at the start by small angles `δ` (`h/2·k1_ψ`,
    /// `h/2·k2_ψ`, `h·k3_ψ`), so their sines and cosines come from `(sin ψ, cos ψ)` by the
    /// addition theorem with a series for `sin δ`, `cos δ` (exact to rounding; see
    /// the private `small_sin_cos`), and so does `(sin ψ, cos ψ)` of the end pose: no transcendental call
    /// inside a control period ([`Plant::advance`] refreshes `sin ψ`, `cos ψ` exactly once per
    /// period, so rounding cannot accumulate).
    #[inline]
    pub fn rk4_step(&mut self, t: f64, h: f64, u: &[f64; 3], disturbance: &DisturbanceField) {
        let zero = disturbance.is_zero();
        if zero {
            // F ≡ 0: the stage angles are ψ, ψ + δ, ψ + δ, ψ + 2δ with δ = h W / 2, so
            // k2 = k3 and RK4 reads x ← x + h/6 (k1 + 4 k2 + k4), ψ ← ψ + h W.
            let sc = self.sin_cos;
            let r = self.small(0.5 * h * u[2]);
            let (s, c) = r;
            let sc2 = rotate(sc, r);
            let sc4 = rotate(sc, (2.0 * s * c, c * c - s * s));
            let k1 = pose_rate(sc, u, &[0.0; 3]);
            let k2 = pose_rate(sc2, u, &[0.0; 3]);
            let k4 = pose_rate(sc4, u, &[0.0; 3]);
            self.pose[0] += h / 6.0 * (k1[0] + 4.0 * k2[0] + k4[0]);
            self.pose[1] += h / 6.0 * (k1[1] + 4.0 * k2[1] + k4[1]);
            self.pose[2] += h * u[2];
            self.sin_cos = sc4;
            return;
        }
        let p = self.pose;
        let sc = self.sin_cos;
        // Same instant up to rounding of `t + h` (the sub-step grid): reuse.
        let f0 = if (self.last_disturbance.0 - t).abs() <= 1e-12 {
            self.last_disturbance.1
        } else {
            disturbance.eval(t)
        };
        let fm = disturbance.eval(t + 0.5 * h);
        let f1 = disturbance.eval(t + h);
        self.last_disturbance = (t + h, f1);
        let k1 = pose_rate(sc, u, &f0);
        let d2 = 0.5 * h * k1[2];
        let r2 = self.small(d2);
        let sc2 = rotate(sc, r2);
        let k2 = pose_rate(sc2, u, &fm);
        let d3 = 0.5 * h * k2[2];
        let sc3 = if d3 == d2 {
            sc2
        } else {
            rotate(sc, self.small(d3))
        };
        let k3 = pose_rate(sc3, u, &fm);
        let d4 = h * k3[2];
        let sc4 = if d4 == 2.0 * d2 {
            // Double angle of δ2.
            let (s, c) = r2;
            rotate(sc, (2.0 * s * c, c * c - s * s))
        } else {
            rotate(sc, self.small(d4))
        };
        let k4 = pose_rate(sc4, u, &f1);
        for a in 0..3 {
            self.pose[a] = p[a] + h / 6.0 * (k1[a] + 2.0 * (k2[a] + k3[a]) + k4[a]);
        }
        let turn = self.pose[2] - p[2];
        self.sin_cos = if turn == d4 {
            sc4
        } else {
            rotate(sc, self.small(turn))
        };
    }

    /// Integrates over one control period `[t0, t0 + period]` in `substeps` RK4 sub-steps,
    /// applying the commands arriving through `channel` at their arrival times.
    pub fn advance(
        &mut self,
        t0: f64,
        period: f64,
        substeps: usize,
        channel: &mut CommandChannel,
        disturbance: &DisturbanceField,
    ) {
        let n = substeps.max(1);
        let h = period / n as f64;
        self.sin_cos = self.pose[2].sin_cos();
        for i in 0..n {
            let mut s = t0 + i as f64 * h;
            let end = if i + 1 == n {
                t0 + period
            } else {
                t0 + (i + 1) as f64 * h
            };
            channel.deliver_until(s);
            while let Some(a) = channel.next_arrival() {
                if a >= end - ARRIVAL_TOLERANCE {
                    break;
                }
                self.rk4_step(s, a - s, &channel.current(), disturbance);
                s = a;
                channel.deliver_until(s);
            }
            self.rk4_step(s, end - s, &channel.current(), disturbance);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::disturbance::{Disturbance, DisturbanceTerm};
    use proptest::prelude::*;

    fn no_disturbance() -> DisturbanceField {
        DisturbanceField::new(&Disturbance::default(), 1.0, 0.005, 0)
    }

    /// Closed form for a constant body command with `W ≠ 0`: the robot moves on a circular
    /// arc, `ψ(t) = ψ0 + W t` and
    /// `x = x0 + [Vx (sin ψ − sin ψ0) + Vy (cos ψ − cos ψ0)] / W`,
    /// `y = y0 + [−Vx (cos ψ − cos ψ0) + Vy (sin ψ − sin ψ0)] / W`.
    fn arc(p0: [f64; 3], u: [f64; 3], t: f64) -> [f64; 3] {
        let (vx, vy, w) = (u[0], u[1], u[2]);
        let psi = p0[2] + w * t;
        [
            p0[0] + (vx * (psi.sin() - p0[2].sin()) + vy * (psi.cos() - p0[2].cos())) / w,
            p0[1] + (-vx * (psi.cos() - p0[2].cos()) + vy * (psi.sin() - p0[2].sin())) / w,
            psi,
        ]
    }

    proptest! {
        #[test]
        fn rk4_follows_the_circular_arc(
            vx in -0.5f64..0.5, vy in -0.5f64..0.5, w in 0.2f64..4.0, sign in prop::bool::ANY,
            x0 in -1.0f64..1.0, y0 in -1.0f64..1.0, psi0 in -3.0f64..3.0,
        ) {
            let w = if sign { w } else { -w };
            let u = [vx, vy, w];
            let p0 = [x0, y0, psi0];
            let mut plant = Plant::new(p0);
            let d = no_disturbance();
            let ts = 0.005;
            let mut ch = CommandChannel::new(u, 2);
            for k in 0..2000 {
                plant.advance(k as f64 * ts, ts, 4, &mut ch, &d);
            }
            let exact = arc(p0, u, 10.0);
            let got = plant.pose();
            for a in 0..3 {
                prop_assert!((got[a] - exact[a]).abs() < 1e-10, "axis {a}: {got:?} vs {exact:?}");
            }
        }
    }

    proptest! {
        #[test]
        fn small_angle_sin_cos_matches_std(d in -0.2f64..0.2, psi in -10.0f64..10.0) {
            let (s, c) = small_sin_cos(d);
            prop_assert!((s - d.sin()).abs() <= 2e-17 + 2e-16 * d.abs());
            prop_assert!((c - d.cos()).abs() <= 2e-16);
            let (s2, c2) = rotate(psi.sin_cos(), small_sin_cos(d));
            prop_assert!((s2 - (psi + d).sin()).abs() < 1e-15);
            prop_assert!((c2 - (psi + d).cos()).abs() < 1e-15);
        }
    }

    #[test]
    fn rk4_error_is_fourth_order() {
        let u = [0.3, -0.1, 2.0];
        let p0 = [0.0, 0.0, 0.3];
        let d = no_disturbance();
        let err = |substeps: usize| {
            let mut plant = Plant::new(p0);
            let mut ch = CommandChannel::new(u, 2);
            for k in 0..20 {
                plant.advance(k as f64 * 0.1, 0.1, substeps, &mut ch, &d);
            }
            let e = arc(p0, u, 2.0);
            let g = plant.pose();
            ((g[0] - e[0]).powi(2) + (g[1] - e[1]).powi(2)).sqrt()
        };
        let ratio = err(1) / err(2);
        assert!(
            (12.0..20.0).contains(&ratio),
            "halving h divides the error by {ratio}"
        );
    }

    #[test]
    fn delayed_command_switches_exactly_at_its_arrival() {
        // W = 1 rad/s sent at t = 0 with τ = 0.0123 s (not a multiple of the sub-step):
        // ψ(T) = W (T − τ) exactly, since ψ is linear between arrivals.
        let d = no_disturbance();
        let mut plant = Plant::new([0.0; 3]);
        let mut ch = CommandChannel::new([0.0; 3], 4);
        ch.send(0.0123, [0.0, 0.0, 1.0]);
        for k in 0..10 {
            plant.advance(k as f64 * 0.005, 0.005, 4, &mut ch, &d);
        }
        assert!((plant.pose()[2] - (0.05 - 0.0123)).abs() < 1e-14);
    }

    #[test]
    fn disturbance_adds_to_the_pose_rate() {
        // u = 0 and F = sinusoid on x: x(T) = ∫ A sin(ωt) dt = A (1 − cos ωT)/ω.
        let dist = Disturbance {
            terms: vec![DisturbanceTerm::Sinusoid {
                amplitude: [0.2, 0.0, 0.0],
                frequency: 0.5,
                phase: [0.0; 3],
            }],
        };
        let f = DisturbanceField::new(&dist, 3.0, 0.005, 0);
        let mut plant = Plant::new([0.0; 3]);
        let mut ch = CommandChannel::new([0.0; 3], 2);
        for k in 0..600 {
            plant.advance(k as f64 * 0.005, 0.005, 4, &mut ch, &f);
        }
        let w = core::f64::consts::PI;
        let exact = 0.2 * (1.0 - (w * 3.0).cos()) / w;
        assert!((plant.pose()[0] - exact).abs() < 1e-12);
        assert_eq!(plant.pose()[1], 0.0);
    }
}
