//! Prints a comparison table: every controller on a built-in scenario at a few delays.
//!
//! `cargo run --release -p omniadrc-sim --example compare -- [SCENARIO] [TAU ...]`
//! (default: `paper-simulation 0.5 1.0`).

use omniadrc_sim::{run_batch_metrics_only, ControllerKind, Scenario};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let name = args
        .next()
        .unwrap_or_else(|| "paper-simulation".to_string());
    let mut taus: Vec<f64> = args.map(|a| a.parse()).collect::<Result<_, _>>()?;
    if taus.is_empty() {
        taus = vec![0.5, 1.0];
    }
    let base = Scenario::builtin(&name)?;
    let mut scenarios = Vec::new();
    for &tau in &taus {
        for kind in ControllerKind::ALL {
            let mut s = base.with_delay(tau)?;
            s.controller.kind = kind;
            scenarios.push(s);
        }
    }
    let results = run_batch_metrics_only(&scenarios);
    println!("scenario {name}, horizon {} s", base.run.duration);
    println!(
        "{:>6} {:>16} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "tau", "controller", "rmse_x", "rmse_y", "rmse_psi", "st_x", "st_y", "st_psi", "diverged"
    );
    for (s, r) in scenarios.iter().zip(results) {
        let m = r?;
        println!(
            "{:>6.3} {:>16} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9}",
            s.controller.delay,
            s.controller.kind.name(),
            m.overall.rmse[0],
            m.overall.rmse[1],
            m.overall.rmse[2],
            m.steady.rmse[0],
            m.steady.rmse[1],
            m.steady.rmse[2],
            m.divergence_time
                .map_or("no".to_string(), |t| format!("{t:.2}s")),
        );
    }
    Ok(())
}
