"""Results checked against oracles that share no code with what they check: scipy's
``solve_ivp`` with a delay draw and a motor clamp written here from their documented contract,
and hand-computed metrics of the live-session (board estimate) path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import omniadrc
from omniadrc import _native
from omniadrc.link.session import realtime_metrics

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
