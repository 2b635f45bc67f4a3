"""The simulator's plant (RK4, held commands, delay, disturbance) against scipy's solve_ivp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import omniadrc

TS = 0.005


def commands(n: int, seed: int = 3) -> np.ndarray:
    """A fixed, non-trivial command sequence: smooth part plus random steps."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * TS
    u = np.column_stack([0.3 * np.cos(0.7 * t), 0.2 * np.sin(1.3 * t), 1.5 * np.sin(0.4 * t)])
    return u + 0.05 * rng.standard_normal((n, 3))


def reference_solution(x0, u, delay, force):
    """Piecewise integration with solve_ivp: command k acts on [k·Ts + delay, (k+1)·Ts + delay),
    zero before the first arrival. Returns the state at 0, Ts, …, n·Ts."""
    n = len(u)
    samples = np.arange(n + 1) * TS
    arrivals = np.arange(n) * TS + delay
    events = np.unique(np.round(np.concatenate([samples, arrivals[arrivals < n * TS]]), 12))
    x = np.array(x0, dtype=float)
    out = {0.0: x.copy()}
    for a, b in zip(events[:-1], events[1:], strict=True):
        k = math.floor((a - delay) / TS + 1e-7)
        uk = np.zeros(3) if k < 0 else u[k]

        def rhs(t, s, uk=uk):
            c, sn = math.cos(s[2]), math.sin(s[2])
            f = force(t)
            return [c * uk[0] - sn * uk[1] + f[0], sn * uk[0] + c * uk[1] + f[1], uk[2] + f[2]]

        sol = solve_ivp(rhs, (a, b), x, method="DOP853", rtol=1e-12, atol=1e-13)
        x = sol.y[:, -1]
        out[round(b, 12)] = x.copy()
    return np.array([out[round(t, 12)] for t in samples])


def no_force(t):
    return (0.0, 0.0, 0.0)


@pytest.mark.parametrize("delay", [0.0, 0.1, 0.0125])
def test_plant_matches_solve_ivp_without_disturbance(delay):
    u = commands(400)
    x0 = [0.2, -0.1, 3.0]  # ψ crosses π: the plant's heading stays continuous
    core = omniadrc.integrate_plant(x0, u, TS, substeps=4, delay=delay)
    ref = reference_solution(x0, u, delay, no_force)
    assert core.shape == (401, 3)
    np.testing.assert_allclose(core, ref, rtol=0, atol=1e-9)
    assert np.max(core[:, 2]) > math.pi


def test_plant_matches_solve_ivp_with_sinusoidal_disturbance():
    u = commands(400, seed=5)
    amp, freq = np.array([0.05, -0.03, 0.1]), 0.5
    phase = np.array([0.0, 1.0, 0.5])
    dist = {"terms": [{"kind": "sinusoid", "amplitude": amp.tolist(), "frequency": freq,
                       "phase": phase.tolist()}]}

    def force(t):
        return amp * np.sin(2 * math.pi * freq * t + phase)

    x0 = [0.0, 0.0, 0.0]
    core = omniadrc.integrate_plant(x0, u, TS, substeps=4, delay=0.05, disturbance=dist)
    ref = reference_solution(x0, u, 0.05, force)
    # RK4 with h = Ts/4 on a time-varying F: local error ~ h^5, far below 1e-8 here.
    np.testing.assert_allclose(core, ref, rtol=0, atol=1e-8)


def test_plant_errors():
    with pytest.raises(ValueError):
        omniadrc.integrate_plant([0, 0, 0], np.zeros((3, 2)), TS)
    with pytest.raises(ValueError):
        omniadrc.integrate_plant([0, 0, 0], np.zeros((3, 3)), -TS)
    with pytest.raises(ValueError):
        omniadrc.integrate_plant([0, 0, 0], np.zeros((3, 3)), TS, delay=-1.0)
    with pytest.raises(ValueError, match="disturbance"):
        omniadrc.integrate_plant([0, 0, 0], np.zeros((3, 3)), TS, disturbance={"terms": 3})
