//! Simulator speed on one core: the paper-experiment scenario (60 s of robot time, 12 000
//! control steps at 200 Hz, p = 5, τ = 0.1 s, 4 RK4 sub-steps), run repeatedly for about a
//! second, with and without recording the time series.
//!
//! `cargo run --release -p omniadrc-sim --example bench [-- SCENARIO [RUNS]]`: with RUNS,
//! exactly that many runs per mode (for `perf stat` on a busy machine), else about a second
//! per mode.
//!
//! Prints `sim_steps_per_s: N` (metrics-only path) and `sim_steps_per_s_with_series: N` on
//! lines of their own.

use std::time::Instant;

use omniadrc_sim::{run, run_metrics_only, Scenario};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "paper-experiment".to_string());
    let fixed_runs: Option<usize> = std::env::args().nth(2).map(|a| a.parse()).transpose()?;
    let mut scenario = Scenario::builtin(&name)?;
    scenario.run.duration = 60.0;
    let steps = scenario.steps();

    // Warm up (page in, caches) and check the run is sane.
    let reference = run_metrics_only(&scenario)?;
    assert!(!reference.diverged, "the benchmark scenario diverged");

    let measure = |with_series: bool| -> Result<f64, Box<dyn std::error::Error>> {
        let start = Instant::now();
        let mut runs = 0usize;
        loop {
            let done = match fixed_runs {
                Some(n) => runs >= n,
                None => runs >= 3 && start.elapsed().as_secs_f64() >= 1.0,
            };
            if done {
                break;
            }
            if with_series {
                let r = run(&scenario)?;
                assert_eq!(r.metrics, reference);
            } else {
                let m = run_metrics_only(&scenario)?;
                assert_eq!(m, reference);
            }
            runs += 1;
        }
        Ok((runs * steps) as f64 / start.elapsed().as_secs_f64())
    };
    let metrics_only = measure(false)?;
    let with_series = measure(true)?;
    println!("scenario: {name}, {steps} steps per run");
    println!("sim_steps_per_s: {metrics_only:.0}");
    println!("sim_steps_per_s_with_series: {with_series:.0}");
    Ok(())
}
