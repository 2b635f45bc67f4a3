//! Deterministic fuzz campaign of the wire protocol's frame decoder: short in `make test`,
//! 3·10⁶ cases in `make bench`, 10⁸ in `make fuzz-long`.
//!
//! ```text
//! cargo run --release -p omniadrc-fuzz --bin fuzz_protocol -- --cases 1000000 [--seed 1]
//! ```
//!
//! Prints `fuzz_cases: N` and `fuzz_failures: M` (then seed, bytes, rejected frames, cases per
//! second and, on failure, the first failing case with the seed that reproduces it through
//! `omniadrc_fuzz::fuzz_one`). Exits with status 1 if any case failed, 2 on
//! bad arguments.

use omniadrc_fuzz::{fuzz_decoder, FuzzCase};
use std::process::ExitCode;
use std::time::Instant;

fn parse_args() -> Result<(u64, u64), String> {
    let mut cases = 100_000u64;
    let mut seed = 1u64;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |name: &str| {
            args.next()
                .ok_or_else(|| format!("{name} needs a value"))?
                .replace('_', "")
                .parse::<u64>()
                .map_err(|e| format!("{name}: {e}"))
        };
        match a.as_str() {
            "--cases" => cases = value("--cases")?,
            "--seed" => seed = value("--seed")?,
            "-h" | "--help" => {
                return Err("usage: fuzz_protocol [--cases N] [--seed S]".to_string());
            }
            other => return Err(format!("unknown argument {other:?} (try --help)")),
        }
    }
    Ok((cases, seed))
}

fn main() -> ExitCode {
    let (cases, seed) = match parse_args() {
        Ok(v) => v,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    let start = Instant::now();
    let report = fuzz_decoder(seed, cases);
    let seconds = start.elapsed().as_secs_f64();
    println!("{report}");
    println!("fuzz_seconds: {seconds:.3}");
    if seconds > 0.0 {
        println!(
            "fuzz_cases_per_second: {:.0}",
            report.cases as f64 / seconds
        );
    }
    let kinds: Vec<String> = FuzzCase::ALL
        .iter()
        .zip(report.per_kind)
        .map(|(k, n)| format!("{k:?}={n}"))
        .collect();
    println!("fuzz_per_kind: {}", kinds.join(" "));
    if report.failures == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
