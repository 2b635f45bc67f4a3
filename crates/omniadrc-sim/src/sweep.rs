//! Many runs at once: batches in parallel (rayon, all cores) and the search for the largest
//! delay a controller tracks.
//!
//! **Tracking criterion** ([`TrackingCriterion`]): a run *tracks* when it did not diverge and
//! its steady (second-half) position RMSE `√(rmse_x² + rmse_y²)` is at most
//! `max_steady_position_rmse` (default 0.05 m), and, when `max_steady_heading_rmse` is set,
//! its steady ψ RMSE is at most that. NaN metrics never track.
//!
//! **Search** ([`largest_tracked_delay`]): the delay τ is set in both the controller and the
//! plant ([`Scenario::with_delay`]) and the sub-predictor stages are chosen automatically for
//! each τ (`controller.stages` is cleared, so every τ is allowed). A grid reports the largest
//! grid delay up to which *every* grid delay tracks (the first failure ends the tracked range,
//! so a lucky run past a failure does not count). Bisection assumes that tracking is monotone
//! in τ: it works on whole samples of `T_s`, needs `low` to track, and narrows
//! `[last tracked, first failed]` by evaluating as many interior points per round as rayon has
//! threads, until the bracket is at most `tolerance` wide.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{check_non_negative, check_positive, SimError};
use crate::runner::{run, run_metrics_only, RunMetrics, RunResult};
use crate::scenario::{ControllerKind, Scenario};

/// Runs every scenario, in parallel on all cores; results in input order.
pub fn run_batch(scenarios: &[Scenario]) -> Vec<Result<RunResult, SimError>> {
    scenarios.par_iter().map(run).collect()
}

/// [`run_batch`] without time series (for sweeps).
pub fn run_batch_metrics_only(scenarios: &[Scenario]) -> Vec<Result<RunMetrics, SimError>> {
    scenarios.par_iter().map(run_metrics_only).collect()
}

/// When a run counts as tracking (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingCriterion {
    /// Largest steady position RMSE, m (default 0.05).
    pub max_steady_position_rmse: f64,
    /// Largest steady heading RMSE, rad (default: not checked).
    pub max_steady_heading_rmse: Option<f64>,
}

impl Default for TrackingCriterion {
    fn default() -> Self {
        Self {
            max_steady_position_rmse: 0.05,
            max_steady_heading_rmse: None,
        }
    }
}

impl TrackingCriterion {
    /// Whether `metrics` satisfy the criterion.
    pub fn accepts(&self, metrics: &RunMetrics) -> bool {
        if metrics.diverged {
            return false;
        }
        let position = metrics.steady.position_rmse();
        if position.is_nan() || position > self.max_steady_position_rmse {
            return false;
        }
        match self.max_steady_heading_rmse {
            Some(limit) => metrics.steady.rmse[2] <= limit,
            None => true,
        }
    }
}

/// How [`largest_tracked_delay`] chooses the delays to try (seconds).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DelaySearch {
    /// Exactly these delays (each a multiple of `T_s`), any order.
    Grid {
        /// Delays, s.
        delays: Vec<f64>,
    },
    /// Bisection over `[low, high]` down to `tolerance` (all rounded to whole samples).
    Bisection {
        /// A delay expected to track, s.
        low: f64,
        /// A delay expected to fail, s.
        high: f64,
        /// Final bracket width, s (at least one sample).
        tolerance: f64,
    },
}

/// One evaluated delay.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DelayTrial {
    /// Delay τ, s.
    pub delay: f64,
    /// Whether the run tracked.
    pub tracked: bool,
    /// Its metrics.
    pub metrics: RunMetrics,
}

/// What [`largest_tracked_delay`] found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DelaySearchResult {
    /// The controller searched.
    #[serde(with = "crate::scenario::controller_kind_name")]
    pub controller: ControllerKind,
    /// The largest delay that tracks (see the module documentation), s; `None` if the
    /// smallest delay tried already fails.
    pub largest_tracked_delay: Option<f64>,
    /// The smallest delay found to fail above it, s; `None` if every delay tried tracks.
    pub first_failed_delay: Option<f64>,
    /// Every run, sorted by delay.
    pub trials: Vec<DelayTrial>,
}

fn trial_scenario(
    base: &Scenario,
    controller: ControllerKind,
    delay: f64,
) -> Result<Scenario, SimError> {
    let mut s = base.with_delay(delay)?;
    s.controller.kind = controller;
    s.controller.stages = None;
    Ok(s)
}

fn evaluate(
    base: &Scenario,
    controller: ControllerKind,
    delays: &[f64],
    criterion: &TrackingCriterion,
) -> Result<Vec<DelayTrial>, SimError> {
    let scenarios = delays
        .iter()
        .map(|&d| trial_scenario(base, controller, d))
        .collect::<Result<Vec<_>, _>>()?;
    run_batch_metrics_only(&scenarios)
        .into_iter()
        .zip(delays)
        .map(|(r, &delay)| {
            r.map(|metrics| DelayTrial {
                delay,
                tracked: criterion.accepts(&metrics),
                metrics,
            })
        })
        .collect()
}

/// Searches the largest delay `controller` tracks on `base` (see the module documentation
/// for the criterion and the search rules). Errors: invalid search parameters (field
/// `search.*`) or a scenario that does not run at some delay.
pub fn largest_tracked_delay(
    base: &Scenario,
    controller: ControllerKind,
    search: &DelaySearch,
    criterion: &TrackingCriterion,
) -> Result<DelaySearchResult, SimError> {
    base.validate()?;
    check_non_negative(
        "criterion.max_steady_position_rmse",
        criterion.max_steady_position_rmse,
    )?;
    let ts = base.run.sample_time;
    let mut trials = match search {
        DelaySearch::Grid { delays } => {
            if delays.is_empty() {
                return Err(SimError::invalid(
                    "search.delays",
                    "must hold at least one delay",
                ));
            }
            let mut sorted = delays.clone();
            sorted.sort_by(f64::total_cmp);
            sorted.dedup();
            evaluate(base, controller, &sorted, criterion)?
        }
        DelaySearch::Bisection {
            low,
            high,
            tolerance,
        } => {
            check_non_negative("search.low", *low)?;
            check_positive("search.tolerance", *tolerance)?;
            if high.is_nan() || high <= low {
                return Err(SimError::invalid(
                    "search.high",
                    format!("must be above search.low ({low}), got {high}"),
                ));
            }
            let samples = |d: f64| (d / ts).round() as usize;
            let (mut lo, mut hi) = (samples(*low), samples(*high).max(samples(*low) + 1));
            let tol = samples(*tolerance).max(1);
            let at = |n: usize| n as f64 * ts;
            let mut trials = evaluate(base, controller, &[at(lo), at(hi)], criterion)?;
            if trials[0].tracked && !trials[1].tracked {
                let width = rayon::current_num_threads().max(1);
                while hi - lo > tol {
                    let span = hi - lo;
                    let mut points: Vec<usize> = (1..=width)
                        .map(|j| lo + span * j / (width + 1))
                        .filter(|&n| n > lo && n < hi)
                        .collect();
                    points.dedup();
                    if points.is_empty() {
                        break;
                    }
                    let delays: Vec<f64> = points.iter().map(|&n| at(n)).collect();
                    let round = evaluate(base, controller, &delays, criterion)?;
                    match round.iter().position(|t| !t.tracked) {
                        Some(0) => hi = points[0],
                        Some(i) => {
                            lo = points[i - 1];
                            hi = points[i];
                        }
                        None => lo = *points.last().unwrap_or(&lo),
                    }
                    trials.extend(round);
                }
            }
            trials
        }
    };
    trials.sort_by(|a, b| a.delay.total_cmp(&b.delay));
    let first_fail = trials.iter().position(|t| !t.tracked);
    let (largest, failed) = match first_fail {
        None => (trials.last().map(|t| t.delay), None),
        Some(0) => (None, Some(trials[0].delay)),
        Some(i) => (Some(trials[i - 1].delay), Some(trials[i].delay)),
    };
    Ok(DelaySearchResult {
        controller,
        largest_tracked_delay: largest,
        first_failed_delay: failed,
        trials,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runner::AxisMetrics;

    fn base() -> Scenario {
        let mut s = Scenario::builtin("paper-experiment-disturbed").unwrap();
        s.run.duration = 30.0;
        s
    }

    #[test]
    fn batch_runs_in_input_order_and_matches_single_runs() {
        let mut scenarios = Vec::new();
        for (i, kind) in ControllerKind::ALL.into_iter().enumerate() {
            let mut s = base().with_delay(0.05 * (i + 1) as f64).unwrap();
            s.run.duration = 2.0;
            s.controller.kind = kind;
            scenarios.push(s);
        }
        let mut bad = scenarios[0].clone();
        bad.observer.order = 0;
        scenarios.push(bad);
        let metrics = run_batch_metrics_only(&scenarios);
        let full = run_batch(&scenarios);
        assert_eq!(metrics.len(), 5);
        for (i, s) in scenarios.iter().enumerate().take(4) {
            let single = run_metrics_only(s).unwrap();
            assert_eq!(metrics[i].as_ref().unwrap(), &single);
            assert_eq!(full[i].as_ref().unwrap().metrics, single);
        }
        assert_eq!(
            metrics[4].as_ref().unwrap_err().field(),
            Some("observer.order")
        );
    }

    #[test]
    fn criterion_rejects_divergence_and_nan() {
        let axis = |r: f64| AxisMetrics {
            rmse: [r, r, 0.0],
            iae: [0.0; 3],
            peak: [0.0; 3],
        };
        let mut m = RunMetrics {
            overall: axis(0.01),
            steady: axis(0.01),
            diverged: false,
            divergence_time: None,
            horizon_s: 1.0,
            steady_start_s: 0.5,
            steps: 200,
            effort: [0.0; 3],
            effort_steady: [0.0; 3],
            floor: [0.0; 3],
            floor_with_noise: [0.0; 3],
            delay_estimate: None,
        };
        let c = TrackingCriterion::default();
        assert!(c.accepts(&m));
        m.steady = axis(0.04);
        assert!(!c.accepts(&m), "√2·0.04 > 0.05");
        m.steady = axis(f64::NAN);
        assert!(!c.accepts(&m));
        m.steady = axis(0.01);
        m.diverged = true;
        assert!(!c.accepts(&m));
        m.diverged = false;
        m.steady.rmse[2] = 0.2;
        let strict = TrackingCriterion {
            max_steady_heading_rmse: Some(0.1),
            ..c
        };
        assert!(!strict.accepts(&m));
    }

    #[test]
    fn grid_search_finds_a_longer_tracked_delay_for_the_proposed_scheme() {
        let criterion = TrackingCriterion {
            max_steady_position_rmse: 0.01,
            max_steady_heading_rmse: None,
        };
        let grid = DelaySearch::Grid {
            delays: vec![0.3, 0.1, 0.2, 0.5],
        };
        let proposed =
            largest_tracked_delay(&base(), ControllerKind::Proposed, &grid, &criterion).unwrap();
        let b0 = largest_tracked_delay(&base(), ControllerKind::NoPrediction, &grid, &criterion)
            .unwrap();
        let delays: Vec<f64> = proposed.trials.iter().map(|t| t.delay).collect();
        assert_eq!(delays, vec![0.1, 0.2, 0.3, 0.5]);
        let p = proposed.largest_tracked_delay.unwrap_or(0.0);
        let b = b0.largest_tracked_delay.unwrap_or(0.0);
        assert!(p > b, "proposed {p} s vs B0 {b} s: {proposed:?} {b0:?}");
        // Everything up to the largest tracked delay tracked, the next one did not.
        for t in &proposed.trials {
            assert_eq!(t.tracked, t.delay <= p, "{t:?}");
        }
        assert!(
            Some(p) < proposed.first_failed_delay.or(Some(f64::INFINITY)),
            "{proposed:?}"
        );
    }

    #[test]
    fn bisection_brackets_the_largest_tracked_delay() {
        let criterion = TrackingCriterion {
            max_steady_position_rmse: 0.01,
            max_steady_heading_rmse: None,
        };
        let search = DelaySearch::Bisection {
            low: 0.05,
            high: 0.6,
            tolerance: 0.02,
        };
        let r =
            largest_tracked_delay(&base(), ControllerKind::Proposed, &search, &criterion).unwrap();
        let lo = r.largest_tracked_delay.unwrap();
        let hi = r.first_failed_delay.unwrap();
        assert!(hi > lo && hi - lo <= 0.02 + 1e-9, "{lo} {hi}");
        // Independent runs at both ends agree.
        let at = |d: f64| {
            let mut s = base().with_delay(d).unwrap();
            s.controller.kind = ControllerKind::Proposed;
            criterion.accepts(&run_metrics_only(&s).unwrap())
        };
        assert!(at(lo));
        assert!(!at(hi));
        // Parameter errors name the field.
        let bad = DelaySearch::Bisection {
            low: 0.3,
            high: 0.1,
            tolerance: 0.01,
        };
        assert_eq!(
            largest_tracked_delay(&base(), ControllerKind::Proposed, &bad, &criterion)
                .unwrap_err()
                .field(),
            Some("search.high")
        );
        let empty = DelaySearch::Grid { delays: vec![] };
        assert_eq!(
            largest_tracked_delay(&base(), ControllerKind::Proposed, &empty, &criterion)
                .unwrap_err()
                .field(),
            Some("search.delays")
        );
    }
}
