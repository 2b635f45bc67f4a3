"""Results checked against oracles that share no code with what they check: scipy's
``solve_ivp`` with a delay draw and a motor clamp written here from their documented contract,
and hand-computed metrics of the live-session (board estimate) path."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_discrete_lyapunov

import omniadrc
from omniadrc import _native
from omniadrc.link.session import realtime_metrics
from omniadrc.scenario import load_scenario, validate_scenario

MASK64 = (1 << 64) - 1


class Xoshiro256pp:
    """xoshiro256++ 1.0 (Blackman & Vigna) seeded by SplitMix64, as the simulator documents
    its random streams: state = four SplitMix64 outputs from
    ``seed ^ (stream · 0xD1B54A32D192ED03)``, uniform doubles from the top 53 bits. Written
    from the published algorithm."""

    def __init__(self, seed: int, stream: int) -> None:
        sm = (seed ^ (stream * 0xD1B54A32D192ED03)) & MASK64
        self.s = []
        for _ in range(4):
            sm = (sm + 0x9E3779B97F4A7C15) & MASK64
            z = sm
            z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
            z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
            self.s.append(z ^ (z >> 31))

    @staticmethod
    def _rotl(x: int, k: int) -> int:
        return ((x << k) | (x >> (64 - k))) & MASK64

    def next_u64(self) -> int:
        s = self.s
        result = (self._rotl((s[0] + s[3]) & MASK64, 23) + s[0]) & MASK64
        t = (s[1] << 17) & MASK64
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = self._rotl(s[3], 45)
        return result

    def uniform(self) -> float:
        return (self.next_u64() >> 11) * 2.0**-53


TS = 0.005
STEPS = 400  # 2 s
R, L, DELTA = 0.03, 0.15, math.pi / 6
NOMINAL, SPREAD, SEED = 0.1, 0.012, 7  # the spread exceeds T_s: commands overtake each other
MAX_WHEEL = 8.0  # rad/s: the start (ψ error of π/2) drives the wheels past it
AMP, FREQ, PHASE = np.array([0.02, -0.015, 0.1]), 0.4, np.array([0.0, 1.0, 2.0])
JACOBIAN = np.array([  # wheel speeds = JACOBIAN @ [vx, vy, w] / r (the paper's kinematics)
    [-math.sin(DELTA), math.cos(DELTA), L],
    [-math.sin(DELTA), -math.cos(DELTA), L],
    [1.0, 0.0, L],
])


def _clamped(u: np.ndarray) -> np.ndarray:
    """The body velocity the wheels produce when each is clamped to ±MAX_WHEEL on its own."""
    wheels = np.clip(JACOBIAN @ u / R, -MAX_WHEEL, MAX_WHEEL)
    return np.linalg.solve(JACOBIAN, wheels * R)


def _force(t: float) -> np.ndarray:
    return AMP * np.sin(2 * math.pi * FREQ * t + PHASE)


def test_simulate_loop_matches_solve_ivp_with_motor_clamp_and_jittered_delay():
    """``simulate()`` itself: the controller's commands as recorded go through a clamp of each
    wheel, a uniform jitter drawn per command and the rule "the newest command that has
    arrived acts"; scipy integrates ξ̇ = R(ψ)u + F(t) piecewise between arrivals and samples.
    Poses, applied commands and the RMSE agree with the simulator's RK4 loop."""
    sc = omniadrc.validate_scenario({
        **omniadrc.load_scenario("paper-experiment"),
        "plant": {"substeps": 4, "initial_pose": [0.55, 0.061, math.pi / 2],
                  "max_wheel_speed": MAX_WHEEL,
                  "delay": {"kind": "jitter", "nominal": NOMINAL, "spread": SPREAD}},
        "disturbance": {"terms": [{"kind": "sinusoid", "amplitude": AMP.tolist(),
                                   "frequency": FREQ, "phase": PHASE.tolist()}]},
        "run": {"duration": STEPS * TS, "sample_time": TS, "seed": SEED,
                "divergence_threshold": 1.0},
    })
    run = omniadrc.simulate(sc)
    assert len(run["t"]) == STEPS and not run["metrics"]["diverged"]
    command = np.asarray(run["command"])
    # The delay of each command, in send order, from the documented stream 3 (delay jitter).
    rng = Xoshiro256pp(SEED, 3)
    delays = np.array([max(0.0, NOMINAL + SPREAD * (2 * rng.uniform() - 1)) for _ in range(STEPS)])
    t_send = np.arange(STEPS) * TS
    arrival = t_send + delays
    sent = np.array([_clamped(u) for u in command])
    assert np.abs(JACOBIAN @ command.T / R).max() > 1.5 * MAX_WHEEL  # the clamp is exercised
    overtaken = sum(
        1 for j in range(STEPS) if np.any(arrival[j + 1:] <= arrival[j])
    )
    assert overtaken > 20  # and so is the "newest arrived" rule

    def applied_at(t: float) -> np.ndarray:
        arrived = np.nonzero(arrival <= t + 1e-9)[0]
        return sent[arrived.max()] if len(arrived) else np.zeros(3)

    def rhs(t, s, u):
        c, sn = math.cos(s[2]), math.sin(s[2])
        f = _force(t)
        return [c * u[0] - sn * u[1] + f[0], sn * u[0] + c * u[1] + f[1], u[2] + f[2]]

    horizon = (STEPS - 1) * TS
    cuts = np.unique(np.concatenate([t_send, arrival[arrival < horizon]]))
    state = np.array(sc["plant"]["initial_pose"], dtype=float)
    poses = {0: state.copy()}
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        sol = solve_ivp(rhs, (a, b), state, args=(applied_at(a),), rtol=1e-11, atol=1e-12)
        state = sol.y[:, -1]
        k = round(b / TS)
        if abs(b - k * TS) < 1e-12:
            poses[k] = state.copy()
    expected = np.array([poses[k] for k in range(STEPS)])
    pose = np.asarray(run["pose"])
    # f32 in the clamp's kinematics: ~1e-7 per command, integrated over 2 s
    assert np.abs(pose - expected).max() < 2e-6
    applied = np.array([applied_at(t) for t in t_send])
    assert np.abs(np.asarray(run["applied"]) - applied).max() < 1e-5
    ref = np.asarray(run["reference"])
    err = expected - ref
    err[:, 2] = np.angle(np.exp(1j * err[:, 2]))
    rmse = np.sqrt(np.mean(err**2, axis=0))
    got = run["metrics"]["rmse"]
    assert [got["x"], got["y"], got["psi"]] == pytest.approx(rmse, rel=1e-4)


def _telemetry(step: int, estimate: list[float], running: bool = True) -> dict:
    """A board answer as the session keeps it (the fields the live metrics read; the board's
    command held constant, so the live effort is 0)."""
    flags = _native.STATE_FLAGS["armed"] | (_native.STATE_FLAGS["running"] if running else 0)
    return {"telemetry": {"step": step, "estimate": estimate, "state_flags": flags,
                          "command": [0.1, 0.0, 0.0]}}


def test_live_metrics_steady_window_is_the_second_half_hand_computed():
    """The board-estimate metrics of a live session, on a constant reference (0, 0, 0): the
    estimate error is 0.01 m in x over the first 6 running steps, 0.03 m over the last 6, and
    ψ is 0.2 rad in the second half only. Hand-computed: RMSE = √((6·0.01² + 6·0.03²)/12),
    steady RMSE (second half) = 0.03, IAE = Σ|e|·T_s; replies of a stopped board are ignored."""
    scenario = {"reference": {"kind": "constant", "pose": [0.0, 0.0, 0.0]}}
    replies = {}
    for k in range(12):
        ex, psi = (0.01, 0.0) if k < 6 else (0.03, 0.2)
        # in arrival order, not step order (the function sorts by step)
        replies[100 + (11 - k)] = _telemetry(k, [ex, -0.5 * ex, psi])
    replies[99] = _telemetry(50, [9.0, 9.0, 3.0], running=False)
    m = realtime_metrics(replies, {}, scenario, TS)
    assert m["steps"] == 12 and m["horizon_s"] == pytest.approx(12 * TS)
    assert m["rmse"]["x"] == pytest.approx(math.sqrt((6 * 0.01**2 + 6 * 0.03**2) / 12), rel=1e-6)
    assert m["rmse"]["y"] == pytest.approx(0.5 * m["rmse"]["x"], rel=1e-6)
    assert m["rmse_steady"]["x"] == pytest.approx(0.03, rel=1e-6)
    assert m["rmse_steady"]["y"] == pytest.approx(0.015, rel=1e-6)
    assert m["rmse_steady"]["psi"] == pytest.approx(0.2, rel=1e-6)
    assert m["rmse"]["psi"] == pytest.approx(0.2 / math.sqrt(2), rel=1e-6)
    assert m["iae"]["x"] == pytest.approx((6 * 0.01 + 6 * 0.03) * TS, rel=1e-6)
    assert m["iae_steady"]["x"] == pytest.approx(6 * 0.03 * TS, rel=1e-6)
    assert m["peak"]["x"] == pytest.approx(0.03, rel=1e-6)
    assert m["peak_steady"]["psi"] == pytest.approx(0.2, rel=1e-6)
    # an odd count: the window starts at index ⌊n/2⌋ (steps 6..12)
    replies[200] = _telemetry(12, [0.03, -0.015, 0.2])
    m = realtime_metrics(replies, {}, scenario, TS)
    assert m["steps"] == 13
    assert m["rmse_steady"]["x"] == pytest.approx(0.03, rel=1e-6)
    no_run = realtime_metrics({1: _telemetry(0, [1.0, 1.0, 1.0], running=False)}, {},
                              scenario, TS)
    assert no_run["steps"] == 0 and math.isnan(no_run["rmse_steady"]["x"])


def test_live_metrics_place_a_blended_start_where_the_board_began():
    """`lab-disturbed` starts its reference at the robot (``[start] reference = "blend"``).
    A board whose estimate is the start pose at step 0 and on the curve after the join
    (10 s: the join takes ≥ 5 s) has tracked perfectly; measured against the bare curve
    instead, step 0 is 5 cm and π/2 rad off. The curve comes from ``Reference`` (no blend)."""
    lab = omniadrc.validate_scenario(omniadrc.load_scenario("lab-disturbed"))
    assert lab["start"]["reference"] == "blend"
    start = [0.55, 0.061, math.pi / 2]
    curve, _ = _native.Reference.of_scenario(lab).sample(10.0)
    replies = {1: _telemetry(0, start), 2: _telemetry(2000, [float(v) for v in curve])}
    placed = realtime_metrics(replies, {}, lab, TS, start=(start, 0.0))
    for axis in ("x", "y", "psi"):
        assert placed["rmse"][axis] < 1e-5, (axis, placed["rmse"])
    # A board whose first measured pose came at 0.5 s holds the start pose until then and
    # blends from there: the curve is reached 0.5 s later than from a start at 0.
    late, _ = _native.Reference.of_scenario(lab).sample(10.5)
    replies_late = {1: _telemetry(0, start), 2: _telemetry(100, start),
                    3: _telemetry(2100, [float(v) for v in late])}
    placed_late = realtime_metrics(replies_late, {}, lab, TS, start=(start, 0.5))
    for axis in ("x", "y", "psi"):
        assert placed_late["rmse"][axis] < 1e-5, (axis, placed_late["rmse"])
    from_zero = realtime_metrics(replies_late, {}, lab, TS, start=(start, 0.0))
    assert from_zero["rmse"]["psi"] > 1e-3
    bare = realtime_metrics(replies, {}, lab, TS)
    c0, _ = _native.Reference.of_scenario(lab).sample(0.0)
    assert bare["rmse"]["x"] == pytest.approx(abs(start[0] - c0[0]) / math.sqrt(2), rel=1e-4)
    assert bare["rmse"]["psi"] > 0.5


def test_the_floor_with_noise_is_the_kalman_filters_prediction_error_solved_by_scipy():
    """``floor_with_noise`` against an independent solution: the discrete algebraic Riccati
    equation of the position-and-walk model by ``scipy.linalg.solve_discrete_are``, its
    posterior covariance, and the prediction error over τ (docs/method.md)."""
    from scipy.linalg import solve_discrete_are

    lab = omniadrc.load_scenario("lab-disturbed")
    for tau in (0.2, 0.5, 2.0):
        sc = omniadrc.validate_scenario({**lab, "controller": {**lab["controller"],
                                                               "delay": tau}})
        sc["run"]["duration"] = 1.0
        (m,) = _native.simulate_batch([sc], True)
        sigma = 0.003
        for axis, r in (("x", 0.0002), ("psi", 0.002)):
            t = sc["run"]["sample_time"]
            a = np.array([[1.0, t], [0.0, 1.0]])
            c = np.array([[1.0, 0.0]])
            q = sigma**2 * np.array([[t**3 / 3, t**2 / 2], [t**2 / 2, t]])
            prior = solve_discrete_are(a.T, c.T, q, np.array([[r * r]]))
            post = prior - prior @ c.T @ c @ prior / (c @ prior @ c.T + r * r)
            h = np.array([1.0, tau])
            expected = math.sqrt(h @ post @ h + sigma**2 * tau**3 / 3)
            assert m["floor_with_noise"][axis] == pytest.approx(expected, rel=1e-6), (tau, axis)
            assert m["floor_with_noise"][axis] > m["floor"][axis]
    # no random walk, no floor
    clean = omniadrc.load_scenario("paper-experiment")
    (m,) = _native.simulate_batch([{**clean, "run": {**clean["run"], "duration": 1.0}}], True)
    assert m["floor_with_noise"] == {"x": 0.0, "y": 0.0, "psi": 0.0}


def _linear_gaussian_loop(tau: float, pole: float, gain: float, cutoff: float, sigma: float,
                          noise: float, sample_time: float) -> tuple[float, float]:
    """Oracle (written here from the model, not from the simulator's code): one axis of the
    loop as a linear-Gaussian system, ``x⁺ = x + T (d + u_(k−N))``, ``d⁺ = d + w`` (the random
    walk of intensity σ², sampled exactly), ``y = x + v`` (white, sd ``noise``), an observer of
    ``(x, d)`` with the double pole ``e^(−pole T)`` (filtered form), and the proposed law with
    the in-flight pose prediction and the command filter,
    ``u_k = (1 − α) u_(k−1) − α (K ẑ_k + d̂_k)``, ``ẑ = x̂ + N T d̂ + T Σ_(j=1..N) u_(k−j)``,
    ``α = 1 − e^(−ω_c T)``. The stationary covariance of plant and observer together (a
    discrete Lyapunov equation) gives the position RMSE (m) and the RMS command rate (m/s²)."""
    t, n_delay = sample_time, round(tau / sample_time)
    n = n_delay + 2  # x, d, u_(k−1) … u_(k−N)
    a = np.zeros((n, n))
    a[0, 0], a[0, 1], a[1, 1], a[0, n - 1] = 1.0, t, 1.0 - 1e-7, t  # d: a walk, barely stable
    for i in range(3, n):
        a[i, i - 1] = 1.0
    b = np.zeros((n, 1))
    b[2, 0] = 1.0
    q = np.zeros((n, n))
    q[:2, :2] = sigma**2 * np.array([[t**3 / 3, t**2 / 2], [t**2 / 2, t]])
    z = math.exp(-pole * t)
    l1 = 1.0 - z * z  # (I − L C) A has the double eigenvalue z
    gain_obs = np.zeros((n, 1))
    gain_obs[:2, 0] = [l1, (2.0 - l1 - 2.0 * z) / t]
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    alpha = 1.0 - math.exp(-cutoff * t)
    g = np.zeros((1, n))  # u_k = −g x̂_k
    g[0, 0] = alpha * gain
    g[0, 1] = alpha * gain * n_delay * t + alpha
    g[0, 2:] = alpha * gain * t
    g[0, 2] -= 1.0 - alpha
    eye = np.eye(n)
    f = np.block([[a, -b @ g], [gain_obs @ c @ a, (eye - gain_obs @ c) @ a - b @ g]])
    h = np.block([[eye, np.zeros((n, 1))], [gain_obs @ c, gain_obs]])
    noise_cov = np.zeros((n + 1, n + 1))
    noise_cov[:n, :n] = q
    noise_cov[n, n] = noise**2
    cov = solve_discrete_lyapunov(f, h @ noise_cov @ h.T)
    rate = np.zeros((1, 2 * n))
    rate[0, n:] = -g[0] / t
    rate[0, 2] -= 1.0 / t
    return math.sqrt(cov[0, 0]), math.sqrt((rate @ cov @ rate.T)[0, 0])


def test_the_simulated_loop_matches_the_linear_gaussian_analysis_of_the_same_design():
    # The analysis behind the tuner's noise-limited start (docs/method.md §7): with only the
    # random walk and the position noise, the simulated loop (RK4 plant, f32 core, observer
    # order 1 with a double pole at 20 rad/s, in-flight law, K = 14, ω_c = 16 rad/s) has the
    # steady error that the linear-Gaussian model of the same loop predicts.
    s = load_scenario("lab-disturbed")
    s["disturbance"]["terms"] = [dict(t, limit=[10.0, 10.0, 10.0]) for t in
                                 s["disturbance"]["terms"] if t["kind"] == "random-walk"]
    s["plant"]["delay"] = {"kind": "constant", "value": 0.5}
    s["measurement"].update(dropout_probability=0.0, heading_noise=0.0)
    s["observer"].update(order=1, damping=1.0, natural_frequency=20.0)
    s["controller"].update(delay=0.5, tracking_gain=14.0, error_prediction="in-flight",
                           command_filter=16.0)
    s["predictor"] = {"mode": "fixed", "terms": 1}
    runs = []
    for seed in range(101, 117):
        s["run"]["seed"] = seed
        runs.append(validate_scenario(json.loads(json.dumps(s))))
    metrics = _native.simulate_batch(runs)
    assert not any(m["diverged"] for m in metrics)
    measured = math.sqrt(np.mean([m["rmse_steady"][a] ** 2 for m in metrics for a in "xy"]))
    predicted, rate = _linear_gaussian_loop(0.5, 20.0, 14.0, 16.0, 0.003, 2e-4, 0.005)
    floor = metrics[0]["floor"]["x"]
    assert predicted / floor == pytest.approx(1.47, abs=0.01)
    # 16 seeds × 2 axes of 50 s: the measured RMS is good to about ±1.5 % (measured 1.484 ×
    # the floor against the model's 1.473 ×).
    assert measured == pytest.approx(predicted, rel=0.03), (measured / floor, predicted / floor)
    # The simulated command also carries the reference's own acceleration: its rate is the
    # model's and that, in quadrature.
    effort = math.sqrt(np.mean([m["effort_steady"][a] ** 2 for m in metrics for a in "xy"]))
    assert rate < effort < math.hypot(rate, 0.1), (rate, effort)
