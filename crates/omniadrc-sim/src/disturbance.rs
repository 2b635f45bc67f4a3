//! External disturbances `F(t)` acting on the plant, `ξ̇ = R(ψ) U(t − τ) + F(t)`.
//!
//! `F` is given in the **world frame**, per axis `[x, y, ψ]`, in m/s, m/s and rad/s (it adds
//! to the pose rate directly: a floor that pushes the robot, wheel slip, a drifting heading).
//! A [`Disturbance`] is a sum of [`DisturbanceTerm`]s (TOML: `[[disturbance.terms]]` tables,
//! each with a `kind`). The terms are deterministic functions of time except `random-walk`,
//! whose path is drawn once per run from the run seed (stream `1000 + term index`), on the
//! control-sample grid, and interpolated linearly between samples so that the RK4 stages see a
//! continuous `F(t)`. The path is drawn as time advances, into a fixed window of
//! [`WALK_WINDOW`] knots, so a run's memory does not grow with its duration; the knots are the
//! same, draw for draw, as drawing the whole path at once.

use std::sync::{Mutex, PoisonError};

use serde::{Deserialize, Serialize};

use crate::error::{
    check_finite, check_non_negative, check_table, interpolation_weights, SimError,
};
use crate::rng::{stream, SimRng};

/// One additive disturbance term (TOML: a table with `kind` and the term's fields).
/// Values are per axis `[x, y, ψ]`, world frame, m/s and rad/s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DisturbanceTerm {
    /// `F = 0`. Lets a file or a command line say "no disturbance" explicitly.
    None,
    /// `F = value`.
    Constant {
        /// Constant value per axis.
        value: [f64; 3],
    },
    /// `F = amplitude · sin(2π·frequency·t + phase)`, per axis.
    Sinusoid {
        /// Amplitude per axis.
        amplitude: [f64; 3],
        /// Frequency, Hz (≥ 0).
        frequency: f64,
        /// Phase per axis, rad (default zero).
        #[serde(default)]
        phase: [f64; 3],
    },
    /// `F = size` for `t ≥ time`, zero before.
    Step {
        /// Switching time, s.
        time: f64,
        /// Size per axis.
        size: [f64; 3],
    },
    /// A drift that grows linearly from `start`: `F = rate · (t − start)` for `t ≥ start`,
    /// zero before, each axis clamped to `±limit` when a limit is given.
    Slope {
        /// Start time, s (default 0).
        #[serde(default)]
        start: f64,
        /// Growth rate per axis, (m/s)/s and (rad/s)/s.
        rate: [f64; 3],
        /// Optional saturation per axis (magnitudes ≥ 0).
        #[serde(default)]
        limit: Option<[f64; 3]>,
    },
    /// Seeded random walk (Brownian drift) started at zero: on the control-sample grid
    /// `W_(j+1) = clamp(W_j + σ·√T_s·N(0,1), ±limit)` per axis, linear in between.
    RandomWalk {
        /// Intensity per axis, (m/s)/√s and (rad/s)/√s (≥ 0).
        sigma: [f64; 3],
        /// Optional clip per axis (magnitudes ≥ 0).
        #[serde(default)]
        limit: Option<[f64; 3]>,
    },
    /// A user-supplied sampled signal, linearly interpolated, end values held outside.
    Sampled {
        /// Sample times, s, strictly increasing.
        times: Vec<f64>,
        /// Values `[x, y, ψ]` at those times.
        values: Vec<[f64; 3]>,
    },
}

/// The total disturbance: the sum of its terms (TOML table `[disturbance]` with
/// `[[disturbance.terms]]`). Default: no term, `F ≡ 0`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Disturbance {
    /// The additive terms.
    pub terms: Vec<DisturbanceTerm>,
}

impl Disturbance {
    /// Names accepted by [`Disturbance::preset`] (the command line's `--disturbance NAME`).
    pub const PRESET_NAMES: [&'static str; 6] = [
        "none",
        "constant",
        "sinusoid",
        "step",
        "slope",
        "random-walk",
    ];

    /// Default size of the presets, 0.05 (m/s on x and y, rad/s on ψ): a few cm/s is what an
    /// uneven floor, a wheel that slips or a pulling cable push a small omni robot by.
    pub const DEFAULT_PRESET_MAGNITUDE: f64 = 0.05;

    /// A ready-made disturbance of size `magnitude` (default
    /// [`Self::DEFAULT_PRESET_MAGNITUDE`]) on all three axes, m/s on x and y and rad/s on ψ:
    ///
    /// | name | disturbance |
    /// |---|---|
    /// | `none` | `F ≡ 0` |
    /// | `constant` | `F = m` on every axis |
    /// | `sinusoid` | amplitude `m`, 0.1 Hz, phases `0, π/2, π/4` |
    /// | `step` | `m` from `t = 10 s` |
    /// | `slope` | rises at `m/10` per second from `t = 0`, saturates at `m` (after 10 s) |
    /// | `random-walk` | `σ = m/√10` per √s (standard deviation `m` after 10 s), clipped at `2m` |
    pub fn preset(name: &str, magnitude: Option<f64>) -> Result<Self, SimError> {
        let m = magnitude.unwrap_or(Self::DEFAULT_PRESET_MAGNITUDE);
        check_non_negative("disturbance.magnitude", m)?;
        let all = [m, m, m];
        let term = match name {
            "none" => return Ok(Self::default()),
            "constant" => DisturbanceTerm::Constant { value: all },
            "sinusoid" => DisturbanceTerm::Sinusoid {
                amplitude: all,
                frequency: 0.1,
                phase: [
                    0.0,
                    core::f64::consts::FRAC_PI_2,
                    core::f64::consts::FRAC_PI_4,
                ],
            },
            "step" => DisturbanceTerm::Step {
                time: 10.0,
                size: all,
            },
            "slope" => DisturbanceTerm::Slope {
                start: 0.0,
                rate: [m / 10.0; 3],
                limit: Some(all),
            },
            "random-walk" => DisturbanceTerm::RandomWalk {
                sigma: [m / 10f64.sqrt(); 3],
                limit: Some([2.0 * m; 3]),
            },
            other => {
                return Err(SimError::invalid(
                    "disturbance",
                    format!(
                        "unknown preset {other:?}; expected one of {}",
                        Self::PRESET_NAMES.join(", ")
                    ),
                ))
            }
        };
        Ok(Self { terms: vec![term] })
    }

    /// Checks every term; errors name `disturbance.terms[i].<field>`.
    pub fn validate(&self) -> Result<(), SimError> {
        for (i, term) in self.terms.iter().enumerate() {
            let f = format!("disturbance.terms[{i}]");
            let vec3 = |name: &str, v: &[f64; 3]| -> Result<(), SimError> {
                for (a, &x) in v.iter().enumerate() {
                    check_finite(&format!("{f}.{name}[{a}]"), x)?;
                }
                Ok(())
            };
            let vec3_nonneg = |name: &str, v: &[f64; 3]| -> Result<(), SimError> {
                for (a, &x) in v.iter().enumerate() {
                    check_non_negative(&format!("{f}.{name}[{a}]"), x)?;
                }
                Ok(())
            };
            match term {
                DisturbanceTerm::None => {}
                DisturbanceTerm::Constant { value } => vec3("value", value)?,
                DisturbanceTerm::Sinusoid {
                    amplitude,
                    frequency,
                    phase,
                } => {
                    vec3("amplitude", amplitude)?;
                    check_non_negative(&format!("{f}.frequency"), *frequency)?;
                    vec3("phase", phase)?;
                }
                DisturbanceTerm::Step { time, size } => {
                    check_finite(&format!("{f}.time"), *time)?;
                    vec3("size", size)?;
                }
                DisturbanceTerm::Slope { start, rate, limit } => {
                    check_finite(&format!("{f}.start"), *start)?;
                    vec3("rate", rate)?;
                    if let Some(l) = limit {
                        vec3_nonneg("limit", l)?;
                    }
                }
                DisturbanceTerm::RandomWalk { sigma, limit } => {
                    vec3_nonneg("sigma", sigma)?;
                    if let Some(l) = limit {
                        vec3_nonneg("limit", l)?;
                    }
                }
                DisturbanceTerm::Sampled { times, values } => {
                    check_table(&f, times, values.len(), "values")?;
                    for (j, v) in values.iter().enumerate() {
                        vec3(&format!("values[{j}]"), v)?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// A term prepared for evaluation.
#[derive(Clone, Debug)]
enum PreparedTerm {
    Constant([f64; 3]),
    /// `A_a sin(ωt + φ_a) = A_a cos φ_a · sin ωt + A_a sin φ_a · cos ωt`: one `sin_cos`
    /// per evaluation for the three axes.
    Sinusoid {
        omega: f64,
        sin_weight: [f64; 3],
        cos_weight: [f64; 3],
    },
    Step {
        time: f64,
        size: [f64; 3],
    },
    Slope {
        start: f64,
        rate: [f64; 3],
        limit: [f64; 3],
    },
    /// A random walk: knots at `j·dt`, linear in between, last knot held.
    Walk(RandomWalkPath),
    Sampled {
        times: Vec<f64>,
        values: Vec<[f64; 3]>,
    },
}

/// Knots of a random walk kept in memory (24 bytes each): the window of the (private) `RandomWalkPath`.
pub const WALK_WINDOW: usize = 1024;

/// Knots kept behind the newest one asked for when the window slides forward: evaluations
/// may step back a little in time (RK4 stages, the recorder at the start of a period).
const WALK_HISTORY: usize = 16;

/// A random walk drawn on demand: knot `j` at `j·dt` is
/// `W_j = clamp(W_(j−1) + σ·√dt·N(0,1), ±limit)`, `W_0 = 0`, for `j < knots`.
///
/// The knots in memory are a window `first ..first + window.len()` of at most
/// [`WALK_WINDOW`]; asking for a later knot draws on (the window slides, keeping
/// [`WALK_HISTORY`] knots behind), asking for one before the window redraws from `W_0`
/// (deterministic, the same numbers, O(j): the simulator never does it, it moves forward in
/// time).
/// The window sits behind a `Mutex` (uncontended: one run evaluates its field on one thread)
/// so that a field, and the Python objects that hold one, may move between threads.
#[derive(Debug)]
struct RandomWalkPath {
    dt: f64,
    /// `σ·√dt` per axis.
    step: [f64; 3],
    limit: [f64; 3],
    /// Total number of knots (at least 2); the last one is held after it.
    knots: usize,
    seed: u64,
    stream: u64,
    window: Mutex<WalkWindow>,
}

#[derive(Clone, Debug)]
struct WalkWindow {
    /// Positioned after the draws of the last knot in `path`.
    rng: SimRng,
    /// Index of `path[0]`.
    first: usize,
    path: Vec<[f64; 3]>,
}

impl Clone for RandomWalkPath {
    fn clone(&self) -> Self {
        let window = self
            .window
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        Self {
            dt: self.dt,
            step: self.step,
            limit: self.limit,
            knots: self.knots,
            seed: self.seed,
            stream: self.stream,
            window: Mutex::new(window),
        }
    }
}

impl RandomWalkPath {
    fn new(sigma: &[f64; 3], limit: &[f64; 3], knots: usize, dt: f64, seed: u64, i: usize) -> Self {
        let stream = stream::RANDOM_WALK_BASE + i as u64;
        let scale = dt.sqrt();
        Self {
            dt,
            step: core::array::from_fn(|a| sigma[a] * scale),
            limit: *limit,
            knots: knots.max(2),
            seed,
            stream,
            window: Mutex::new(Self::start(seed, stream)),
        }
    }

    /// The window holding only `W_0 = 0`, the generator fresh.
    fn start(seed: u64, stream: u64) -> WalkWindow {
        let mut path = Vec::with_capacity(WALK_WINDOW);
        path.push([0.0; 3]);
        WalkWindow {
            rng: SimRng::new(seed, stream),
            first: 0,
            path,
        }
    }

    /// Knots `j` and `j + 1` (`j + 1 < knots`).
    fn pair(&self, j: usize) -> ([f64; 3], [f64; 3]) {
        // A panic while the window was held leaves it whole (each step pushes a complete
        // knot), so a poisoned lock is used as it is.
        let mut w = self.window.lock().unwrap_or_else(PoisonError::into_inner);
        if j < w.first {
            *w = Self::start(self.seed, self.stream);
        }
        while j + 1 >= w.first + w.path.len() {
            if w.path.len() == WALK_WINDOW {
                let drop = WALK_WINDOW - WALK_HISTORY;
                w.path.drain(..drop);
                w.first += drop;
            }
            let last = *w.path.last().unwrap_or(&[0.0; 3]);
            let rng = &mut w.rng;
            let next: [f64; 3] = core::array::from_fn(|a| {
                (last[a] + self.step[a] * rng.normal()).clamp(-self.limit[a], self.limit[a])
            });
            w.path.push(next);
        }
        let i = j - w.first;
        (w.path[i], w.path[i + 1])
    }

    /// `W(t)`: linear between knots, the last knot held.
    fn eval(&self, t: f64) -> [f64; 3] {
        let x = (t / self.dt).max(0.0);
        let j = x.floor() as usize;
        if j + 1 >= self.knots {
            return self.pair(self.knots - 2).1;
        }
        let (a, b) = self.pair(j);
        let w = x - j as f64;
        core::array::from_fn(|k| (1.0 - w) * a[k] + w * b[k])
    }
}

/// A [`Disturbance`] ready to be evaluated at any time of one run (random paths drawn as
/// time advances, in a fixed window). Evaluation never allocates.
#[derive(Clone, Debug)]
pub struct DisturbanceField {
    terms: Vec<PreparedTerm>,
}

impl DisturbanceField {
    /// Prepares a validated `disturbance` for a run of `duration` seconds sampled every
    /// `sample_time`, drawing random walks from `seed`.
    pub fn new(disturbance: &Disturbance, duration: f64, sample_time: f64, seed: u64) -> Self {
        let terms = disturbance
            .terms
            .iter()
            .enumerate()
            .filter_map(|(i, term)| match term {
                DisturbanceTerm::None => None,
                DisturbanceTerm::Constant { value } => Some(PreparedTerm::Constant(*value)),
                DisturbanceTerm::Sinusoid {
                    amplitude,
                    frequency,
                    phase,
                } => Some(PreparedTerm::Sinusoid {
                    omega: core::f64::consts::TAU * frequency,
                    sin_weight: core::array::from_fn(|a| amplitude[a] * phase[a].cos()),
                    cos_weight: core::array::from_fn(|a| amplitude[a] * phase[a].sin()),
                }),
                DisturbanceTerm::Step { time, size } => Some(PreparedTerm::Step {
                    time: *time,
                    size: *size,
                }),
                DisturbanceTerm::Slope { start, rate, limit } => Some(PreparedTerm::Slope {
                    start: *start,
                    rate: *rate,
                    limit: limit.unwrap_or([f64::INFINITY; 3]),
                }),
                DisturbanceTerm::RandomWalk { sigma, limit } => {
                    let limit = limit.unwrap_or([f64::INFINITY; 3]);
                    let knots = (duration / sample_time).ceil() as usize + 2;
                    Some(PreparedTerm::Walk(RandomWalkPath::new(
                        sigma,
                        &limit,
                        knots,
                        sample_time,
                        seed,
                        i,
                    )))
                }
                DisturbanceTerm::Sampled { times, values } => Some(PreparedTerm::Sampled {
                    times: times.clone(),
                    values: values.clone(),
                }),
            })
            .collect();
        Self { terms }
    }

    /// `true` when `F ≡ 0` (no term, or only `none` terms).
    pub fn is_zero(&self) -> bool {
        self.terms.is_empty()
    }

    /// `F(t)`, world frame, `[m/s, m/s, rad/s]`.
    pub fn eval(&self, t: f64) -> [f64; 3] {
        let mut f = [0.0; 3];
        for term in &self.terms {
            match term {
                PreparedTerm::Constant(v) => add(&mut f, v),
                PreparedTerm::Sinusoid {
                    omega,
                    sin_weight,
                    cos_weight,
                } => {
                    let (s, c) = (omega * t).sin_cos();
                    for a in 0..3 {
                        f[a] += sin_weight[a] * s + cos_weight[a] * c;
                    }
                }
                PreparedTerm::Step { time, size } => {
                    if t >= *time {
                        add(&mut f, size);
                    }
                }
                PreparedTerm::Slope { start, rate, limit } => {
                    if t > *start {
                        for a in 0..3 {
                            f[a] += (rate[a] * (t - start)).clamp(-limit[a], limit[a]);
                        }
                    }
                }
                PreparedTerm::Walk(walk) => add(&mut f, &walk.eval(t)),
                PreparedTerm::Sampled { times, values } => {
                    let (i, w) = interpolation_weights(times, t);
                    if w == 0.0 {
                        add(&mut f, &values[i]);
                    } else {
                        for a in 0..3 {
                            f[a] += (1.0 - w) * values[i][a] + w * values[i + 1][a];
                        }
                    }
                }
            }
        }
        f
    }
}

fn add(f: &mut [f64; 3], v: &[f64; 3]) {
    for a in 0..3 {
        f[a] += v[a];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 0.005;

    fn field(terms: Vec<DisturbanceTerm>) -> DisturbanceField {
        let d = Disturbance { terms };
        d.validate().unwrap();
        DisturbanceField::new(&d, 20.0, TS, 11)
    }

    #[test]
    fn a_field_and_its_clone_may_move_between_threads() {
        fn send_and_sync<T: Send + Sync>() {}
        send_and_sync::<DisturbanceField>();
        let walk = DisturbanceTerm::RandomWalk {
            sigma: [0.003; 3],
            limit: Some([1.0; 3]),
        };
        let f = field(vec![walk]);
        let g = f.clone();
        let here: Vec<[f64; 3]> = (0..400).map(|k| f.eval(k as f64 * TS)).collect();
        let there =
            std::thread::spawn(move || (0..400).map(|k| g.eval(k as f64 * TS)).collect::<Vec<_>>());
        assert_eq!(here, there.join().unwrap());
    }

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b.iter()).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn none_and_empty_are_zero() {
        assert!(field(vec![]).is_zero());
        let f = field(vec![DisturbanceTerm::None]);
        assert!(f.is_zero());
        assert_eq!(f.eval(3.0), [0.0; 3]);
    }

    #[test]
    fn constant_step_sinusoid_slope() {
        let c = field(vec![DisturbanceTerm::Constant {
            value: [0.1, -0.2, 0.3],
        }]);
        assert_eq!(c.eval(0.0), [0.1, -0.2, 0.3]);
        assert_eq!(c.eval(7.0), [0.1, -0.2, 0.3]);

        let s = field(vec![DisturbanceTerm::Step {
            time: 2.0,
            size: [1.0, 0.0, -1.0],
        }]);
        assert_eq!(s.eval(1.999), [0.0; 3]);
        assert_eq!(s.eval(2.0), [1.0, 0.0, -1.0]);

        let sin = field(vec![DisturbanceTerm::Sinusoid {
            amplitude: [1.0, 2.0, 0.0],
            frequency: 0.25,
            phase: [0.0, core::f64::consts::FRAC_PI_2, 0.0],
        }]);
        assert!(close(sin.eval(1.0), [1.0, 0.0, 0.0])); // quarter period
        assert!(close(sin.eval(0.0), [0.0, 2.0, 0.0]));
        assert!(close(sin.eval(2.0), [0.0, -2.0, 0.0]));

        let slope = field(vec![DisturbanceTerm::Slope {
            start: 1.0,
            rate: [0.1, -0.1, 0.0],
            limit: Some([0.3, 1.0, 0.0]),
        }]);
        assert_eq!(slope.eval(0.5), [0.0; 3]);
        assert!(close(slope.eval(2.0), [0.1, -0.1, 0.0]));
        assert!(close(slope.eval(11.0), [0.3, -1.0, 0.0]));
        let unbounded = field(vec![DisturbanceTerm::Slope {
            start: 0.0,
            rate: [0.1, 0.0, 0.0],
            limit: None,
        }]);
        assert!(close(unbounded.eval(100.0), [10.0, 0.0, 0.0]));
    }

    #[test]
    fn terms_add_up() {
        let f = field(vec![
            DisturbanceTerm::Constant {
                value: [0.1, 0.1, 0.1],
            },
            DisturbanceTerm::Step {
                time: 1.0,
                size: [0.2, 0.0, 0.0],
            },
        ]);
        assert!(close(f.eval(2.0), [0.3, 0.1, 0.1]));
    }

    #[test]
    fn sampled_interpolates_linearly() {
        let f = field(vec![DisturbanceTerm::Sampled {
            times: vec![0.0, 1.0, 2.0],
            values: vec![[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, -1.0, 2.0]],
        }]);
        assert!(close(f.eval(-1.0), [0.0, 1.0, 0.0]));
        assert!(close(f.eval(0.25), [0.25, 1.0, 0.0]));
        assert!(close(f.eval(1.5), [1.0, 0.0, 1.0]));
        assert!(close(f.eval(5.0), [1.0, -1.0, 2.0]));
    }

    #[test]
    fn random_walk_is_seeded_clipped_and_diffuses_at_sigma() {
        let term = DisturbanceTerm::RandomWalk {
            sigma: [0.1, 0.0, 0.1],
            limit: Some([10.0, 10.0, 0.02]),
        };
        let d = Disturbance {
            terms: vec![term.clone()],
        };
        let a = DisturbanceField::new(&d, 20.0, TS, 1);
        let b = DisturbanceField::new(&d, 20.0, TS, 1);
        let c = DisturbanceField::new(&d, 20.0, TS, 2);
        let ts: Vec<f64> = (0..400).map(|k| k as f64 * 0.05 + 0.001).collect();
        let va: Vec<[f64; 3]> = ts.iter().map(|&t| a.eval(t)).collect();
        let vb: Vec<[f64; 3]> = ts.iter().map(|&t| b.eval(t)).collect();
        let vc: Vec<[f64; 3]> = ts.iter().map(|&t| c.eval(t)).collect();
        assert_eq!(va, vb);
        assert_ne!(va, vc);
        assert_eq!(a.eval(0.0), [0.0; 3], "starts at zero");
        assert!(va.iter().all(|v| v[1] == 0.0 && v[2].abs() <= 0.02 + 1e-15));
        // Increments over 1 s have standard deviation σ·√1 = 0.1 (checked over many seeds).
        let mut sq = 0.0;
        let n = 400;
        for seed in 0..n {
            let f = DisturbanceField::new(&d, 2.0, TS, seed);
            sq += (f.eval(1.0)[0] - f.eval(0.0)[0]).powi(2);
        }
        let sd = (sq / n as f64).sqrt();
        assert!((sd - 0.1).abs() < 0.012, "sd {sd}");
        // Continuous in time (linear between knots).
        let x0 = a.eval(1.0)[0];
        let x1 = a.eval(1.0 + 1e-7)[0];
        assert!((x1 - x0).abs() < 1e-5);
    }

    /// The whole path drawn at once (the simulator's earlier way): the oracle of the window.
    fn full_path(sigma: [f64; 3], limit: [f64; 3], knots: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = SimRng::new(seed, stream::RANDOM_WALK_BASE);
        let mut w = [0.0; 3];
        let mut path = vec![w];
        for _ in 1..knots {
            for a in 0..3 {
                w[a] = (w[a] + sigma[a] * TS.sqrt() * rng.normal()).clamp(-limit[a], limit[a]);
            }
            path.push(w);
        }
        path
    }

    #[test]
    fn random_walk_window_gives_the_whole_paths_values() {
        let (sigma, limit) = ([0.05, 0.02, 0.01], [0.03, 1.0, 0.004]);
        let d = Disturbance {
            terms: vec![DisturbanceTerm::RandomWalk {
                sigma,
                limit: Some(limit),
            }],
        };
        let duration = 30.0; // 6000 samples: the window slides several times
        let field = DisturbanceField::new(&d, duration, TS, 5);
        let path = full_path(sigma, limit, 6002, 5);
        let oracle = |t: f64| -> [f64; 3] {
            let x = (t / TS).max(0.0);
            let j = x.floor() as usize;
            if j + 1 >= path.len() {
                return path[path.len() - 1];
            }
            let w = x - j as f64;
            core::array::from_fn(|a| 0.0 + ((1.0 - w) * path[j][a] + w * path[j + 1][a]))
        };
        // Forward in RK4-like stages, small steps back, a jump back to the start, a jump
        // forward past the window, and past the end (last knot held).
        let mut times: Vec<f64> = (0..6000)
            .flat_map(|k| {
                let t = k as f64 * TS;
                [t, t + 0.5 * TS, t + 0.25 * TS, t + TS]
            })
            .collect();
        times.extend([0.0, 1.0, 29.999, 12.3456, 5.0, 40.0, 30.01, 0.001]);
        for &t in &times {
            assert_eq!(field.eval(t), oracle(t), "t = {t}");
        }
        assert!(field.eval(40.0)[0] != 0.0);
    }

    #[test]
    fn presets_exist_for_every_cli_name() {
        for name in Disturbance::PRESET_NAMES {
            let d = Disturbance::preset(name, None).unwrap();
            d.validate().unwrap();
            let f = DisturbanceField::new(&d, 40.0, TS, 0);
            let peak = (0..8000)
                .map(|k| f.eval(k as f64 * TS))
                .map(|v| v[0].abs())
                .fold(0.0, f64::max);
            if name == "none" {
                assert_eq!(peak, 0.0);
            } else {
                assert!(peak > 0.01 && peak <= 0.1 + 1e-12, "{name}: {peak}");
            }
        }
        let big = Disturbance::preset("constant", Some(0.2)).unwrap();
        assert_eq!(
            big.terms,
            vec![DisturbanceTerm::Constant {
                value: [0.2, 0.2, 0.2]
            }]
        );
        let err = Disturbance::preset("wind", None).unwrap_err();
        assert!(err.to_string().contains("random-walk"));
    }

    #[test]
    fn validation_names_the_term_field() {
        let d = Disturbance {
            terms: vec![
                DisturbanceTerm::None,
                DisturbanceTerm::Sampled {
                    times: vec![0.0, 1.0],
                    values: vec![[0.0; 3]],
                },
            ],
        };
        assert_eq!(
            d.validate().unwrap_err().field(),
            Some("disturbance.terms[1].values")
        );
        let d = Disturbance {
            terms: vec![DisturbanceTerm::Sinusoid {
                amplitude: [0.0; 3],
                frequency: -1.0,
                phase: [0.0; 3],
            }],
        };
        assert_eq!(
            d.validate().unwrap_err().field(),
            Some("disturbance.terms[0].frequency")
        );
    }
}
