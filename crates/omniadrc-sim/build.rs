//! Compiles the scenario files of the repository's top-level `scenarios/` folder into the
//! simulator (`scenario::BUILTIN_SCENARIOS`): every `*.toml` there, by file stem, sorted.
//! The Python package reads them from the native module, so there is one copy of each file.

use std::fmt::Write as _;
use std::path::PathBuf;

fn main() {
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let dir = manifest.join("../../scenarios");
    println!("cargo:rerun-if-changed={}", dir.display());
    let mut files: Vec<(String, PathBuf)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("scenario folder {}: {e}", dir.display()))
        .filter_map(|entry| {
            let path = entry.ok()?.path();
            let stem = path.file_stem()?.to_str()?.to_string();
            (path.extension()? == "toml").then_some((stem, path))
        })
        .collect();
    files.sort();
    let mut out = format!(
        "/// The scenario files of `scenarios/`, `(file stem, TOML text)`, sorted by name.\n\
         const SCENARIO_FILES: [(&str, &str); {}] = [\n",
        files.len()
    );
    for (stem, path) in &files {
        println!("cargo:rerun-if-changed={}", path.display());
        let path = path.canonicalize().expect("scenario file path");
        writeln!(
            out,
            "    ({stem:?}, include_str!({:?})),",
            path.display().to_string()
        )
        .expect("write to a String");
    }
    out.push_str("];\n");
    let target = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets it"));
    std::fs::write(target.join("builtin_scenarios.rs"), out).expect("write builtin_scenarios.rs");
}
