"""``omniadrc tune`` on this machine: its time with the default budget and how close the tuned
design comes to the physical floor.

Runs ``omniadrc tune --scenario lab-disturbed --tau 1`` twice (a ``LocalCluster`` on this
machine's cores, default budget): with the default objective (delay mismatch ±30 %, the design
learning the delay online) and matched only (``--mismatch 0``, a fixed delay). Prints, on
lines of their own::

    tune_seconds: S              wall time of the default tune (search + held-out report)
    floor_ratio_tau1: R          its held-out steady RMSE (worse of x, y) / σ √(τ³/3)
    floor_ratio_tau1_matched: R  the same for the matched-only tune
    floor_with_noise_ratio_tau1_matched: R
                                 the matched-only tune's over ``floor_with_noise`` (the best
                                 possible prediction from the noisy poses)
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _tune(out: Path, *extra: str) -> tuple[dict, float]:
    started = time.perf_counter()
    text = subprocess.run(
        [sys.executable, "-m", "omniadrc", "tune", "--scenario", "lab-disturbed", "--tau", "1",
         "--out", str(out), "--json", *extra],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(text), time.perf_counter() - started


def _ratio(r: dict, floor: str = "floor") -> float:
    h = r["holdout"]["rmse_steady"]
    if h["x"] is None or h["y"] is None:
        return float("inf")
    return max(h["x"], h["y"]) / r[floor]["x"]


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        default, seconds = _tune(Path(tmp) / "default")
        matched, _ = _tune(Path(tmp) / "matched", "--mismatch", "0")
    for label, r in (("default (±30 %)", default), ("matched", matched)):
        h = r["holdout"]["rmse_steady"]
        print(f"tune tau = 1 s {label}: held-out steady x {h['x']:.5f} m, y {h['y']:.5f} m, "
              f"floor {r['floor']['x']:.5f} m, params {r['params']}")
    print(f"tune_seconds: {seconds:.1f}")
    print(f"floor_ratio_tau1: {_ratio(default):.2f}")
    print(f"floor_ratio_tau1_matched: {_ratio(matched):.2f}")
    print(f"floor_with_noise_ratio_tau1_matched: {_ratio(matched, 'floor_with_noise'):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
