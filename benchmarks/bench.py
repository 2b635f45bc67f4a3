"""Simulator speed against a plain numpy implementation of the same closed loop.

Runs the ``paper-experiment`` scenario (60 s of robot time, the proposed controller) twice in
this process:

* with the project's simulator (``omniadrc._native.simulate_batch``: the Rust core's f32
  controller against the simulator's f64 RK4 plant, metrics only, one core);
* with :func:`numpy_closed_loop` below: the same loop written directly in numpy.

It checks that both give the same metrics (to the f32-against-f64 tolerance stated in
:data:`METRIC_RTOL`) and prints, on lines of their own::

    sim_steps_per_s: N
    sim_speedup_vs_numpy: R

The numpy loop is this benchmark's *baseline*, the one place outside the core where the
control law is written again, on purpose: it is what a researcher would write without the
project. It follows the core's documented order of operations (``controller/mod.rs``): the
observer is advanced with the previous sample's measurement and applied command, the Taylor
prediction ``F̂(t+τ) = Σ ρ̂i τ^i/i!``, ``U = R(ψ*(t+τ))ᵀ[ξ̇*(t+τ) − K e^(−Kτ) ε − F̂]``, box
saturation, a delay line of ``d = τ/T_s`` samples, and an RK4 plant with 4 sub-steps. The
observer's discrete gains come from the core's gain design (configuration, not the loop).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

import numpy as np

from omniadrc import _native
from omniadrc.scenario import load_scenario

#: Relative tolerance between the f32 core loop and the f64 numpy loop on RMSE and IAE. The
#: two differ only by f32 rounding (~6e-8 relative per operation) accumulated over 12,000
#: steps; 1e-3 is far below any controller or plant difference (a one-sample shift of the
#: delay changes the RMSE by several per cent).
METRIC_RTOL = 1e-3


def _reference(t: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's experiment curve and its derivative: x* = 0.5 cos(2πt/25),
    y* = 0.5 sin(4πt/25), ψ* = 0."""
    wx, wy = 2 * math.pi / 25, 4 * math.pi / 25
    pose = np.array([0.5 * math.cos(wx * t), 0.5 * math.sin(wy * t), 0.0])
    vel = np.array([-0.5 * wx * math.sin(wx * t), 0.5 * wy * math.cos(wy * t), 0.0])
    return pose, vel


def _rot(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a: float) -> float:
    return math.remainder(a, 2 * math.pi)


def numpy_closed_loop(scenario: dict[str, Any]) -> dict[str, np.ndarray]:
    """The paper-experiment closed loop in numpy (baseline); returns rmse, iae, peak (3,)."""
    obs = scenario["observer"]
    run = scenario["run"]
    ts = float(run["sample_time"])
    steps = int(round(float(run["duration"]) / ts))
    tau = float(scenario["controller"]["delay"])
    d = int(round(tau / ts))
    k_gain = np.broadcast_to(np.asarray(scenario["controller"]["tracking_gain"], float), (3,))
    lim = scenario["limits"]
    umax = np.array([lim["max_vx"], lim["max_vy"], lim["max_w"]])
    p = int(obs["order"])
    n = p + 1
    design = _native.design_observer_gains(
        p, obs["damping"], obs["natural_frequency"], obs["extra_pole"], ts=ts
    )
    gains = np.asarray(design["discrete"], float)
    # Exact discretisation of the integrator chain: Φ = Σ (A T)^j / j!, input gain T on ξ̂.
    phi = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            phi[i, j] = ts ** (j - i) / math.factorial(j - i)
    taylor = np.array([tau**i / math.factorial(i) for i in range(p)])
    decay = np.exp(-k_gain * tau)

    state = np.zeros((3, n))
    state[:, 0] = scenario["estimator"]["initial_estimate"]
    pose = np.asarray(scenario["plant"]["initial_pose"], float)
    line = np.zeros((max(d, 1), 3))  # ring buffer of sent commands
    head = 0
    pending: np.ndarray | None = None
    previous_applied = np.zeros(3)
    started = False
    sq = np.zeros(3)
    iae = np.zeros(3)
    peak = np.zeros(3)
    h = ts / 4
    for k in range(steps):
        t = k * ts
        measured = pose.copy()
        measured[2] = _wrap(measured[2])
        applied = line[head].copy() if d > 0 else None  # U_(k−d)
        if started:
            innovation = np.zeros(3)
            if pending is not None:
                innovation = pending - state[:, 0]
                innovation[2] = _wrap(innovation[2])
            v = _rot(state[2, 0]) @ previous_applied
            state = state @ phi.T + np.outer(innovation, gains)
            state[:, 0] += ts * v
        started = True
        ref_now, _ = _reference(t)
        ref_ahead, vel_ahead = _reference(t + tau)
        eps = state[:, 0] - ref_now
        eps[2] = _wrap(eps[2])
        predicted = state[:, 1:] @ taylor
        world = vel_ahead - k_gain * decay * eps - predicted
        command = np.clip(_rot(ref_ahead[2]).T @ world, -umax, umax)
        if applied is None:
            applied = command
        if d > 0:
            line[head] = command
            head = (head + 1) % d
        previous_applied = applied
        pending = measured
        # Metrics at t_k, then the plant over [t_k, t_(k+1)] with U_(k−d) (RK4, 4 sub-steps).
        e = pose - ref_now
        e[2] = _wrap(e[2])
        sq += e * e
        iae += np.abs(e) * ts
        peak = np.maximum(peak, np.abs(e))
        for _ in range(4):
            k1 = _rot(pose[2]) @ applied
            k2 = _rot(pose[2] + h / 2 * k1[2]) @ applied
            k3 = _rot(pose[2] + h / 2 * k2[2]) @ applied
            k4 = _rot(pose[2] + h * k3[2]) @ applied
            pose = pose + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return {"rmse": np.sqrt(sq / steps), "iae": iae, "peak": peak}


def main(argv: list[str] | None = None) -> int:
    """Runs both loops, checks agreement and prints the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="robot time, s")
    parser.add_argument("--repeat", type=int, default=20, help="timed runs of the simulator")
    args = parser.parse_args(argv)

    scenario = load_scenario("paper-experiment")
    scenario["run"]["duration"] = args.duration
    scenario = _native.normalize_scenario(scenario)
    steps = int(round(args.duration / scenario["run"]["sample_time"]))

    rust = _native.simulate_batch([scenario], metrics_only=True)[0]  # warm-up + metrics
    start = time.perf_counter()
    for _ in range(args.repeat):
        _native.simulate_batch([scenario], metrics_only=True)
    rust_s = (time.perf_counter() - start) / args.repeat

    start = time.perf_counter()
    base = numpy_closed_loop(scenario)
    numpy_s = time.perf_counter() - start

    ok = True
    for key in ("rmse", "iae", "peak"):
        ours = np.array([rust[key][a] for a in ("x", "y", "psi")])
        theirs = base[key]
        if not np.allclose(ours, theirs, rtol=METRIC_RTOL, atol=1e-7):
            print(f"metrics differ ({key}): simulator {ours} vs numpy {theirs}", file=sys.stderr)
            ok = False
        else:
            print(f"{key:5s} simulator {np.array2string(ours, precision=6)}  "
                  f"numpy {np.array2string(theirs, precision=6)}")
    print(f"steps: {steps} ({args.duration:g} s at {scenario['run']['sample_time']:g} s)")
    print(f"simulator: {rust_s * 1e3:.2f} ms per run, numpy: {numpy_s * 1e3:.0f} ms per run")
    print(f"sim_steps_per_s: {steps / rust_s:.0f}")
    print(f"sim_speedup_vs_numpy: {numpy_s / rust_s:.0f}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
