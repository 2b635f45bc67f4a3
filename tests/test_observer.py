"""Observer gain design and error dynamics, checked against independent numpy/scipy oracles.

The oracles here are built in the test from the gains alone (companion matrices, the matrix
exponential of the integrator chain by scipy), never taken from the core.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

import omniadrc

PAPER_SIMULATION = dict(order=3, zeta=1.5, wn=5.0, pd=130.0)
PAPER_EXPERIMENT = dict(order=5, zeta=1.0, wn=2.0, pd=20.0)


def desired_poles(p: int, zeta: float, wn: float, pd: float) -> np.ndarray:
    """Roots of (s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1), computed by numpy.roots."""
    quad = np.roots([1.0, 2.0 * zeta * wn, wn * wn]).astype(complex)
    return np.concatenate([quad, np.full(p - 1, -pd, dtype=complex)])


def error_matrix(gains: np.ndarray) -> np.ndarray:
    """Continuous observer error matrix A − L C for the integrator chain (companion form)."""
    n = len(gains)
    a = np.diag(np.ones(n - 1), k=1)
    return a - np.outer(gains, np.eye(n)[0])


def sorted_complex(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((z.imag, z.real))]


def multiplicity(roots: np.ndarray) -> int:
    """Largest number of (numerically) coincident roots."""
    roots = np.asarray(roots, dtype=complex)
    return max(int(np.sum(np.abs(roots - r) <= 1e-12 * (1 + abs(r)))) for r in roots)


def split_tolerance(roots: np.ndarray) -> float:
    """Relative spread of a computed root of multiplicity m: about ε^(1/m) (times a margin)."""
    m = multiplicity(roots)
    return 20 * np.finfo(float).eps ** (1.0 / m) if m > 1 else 1e-12


def assert_same_roots(actual, expected, rtol, atol=0.0):
    """Compare two root sets as multisets (greedy nearest matching, robust to splitting)."""
    actual = list(np.asarray(actual, dtype=complex))
    for e in np.asarray(expected, dtype=complex):
        dist = [abs(a - e) for a in actual]
        i = int(np.argmin(dist))
        assert dist[i] <= atol + rtol * abs(e), (e, actual)
        actual.pop(i)


def test_paper_simulation_gains():
    d = omniadrc.design_observer_gains(**PAPER_SIMULATION)
    assert d["continuous"] == pytest.approx([275, 20825, 260000, 422500], rel=1e-12)


def test_paper_experiment_gains():
    d = omniadrc.design_observer_gains(**PAPER_EXPERIMENT)
    assert d["continuous"] == pytest.approx([84, 2724, 41920, 297600, 768000, 640000], rel=1e-12)


@pytest.mark.parametrize("p", range(1, 7))
@pytest.mark.parametrize("zeta,wn,pd", [(1.5, 5.0, 130.0), (1.0, 2.0, 20.0), (0.6, 3.0, 15.0)])
def test_continuous_poles_are_the_requested_ones(p, zeta, wn, pd):
    d = omniadrc.design_observer_gains(p, zeta, wn, pd)
    gains = np.array(d["continuous"])
    assert gains.shape == (p + 1,)
    expected = desired_poles(p, zeta, wn, pd)
    # The characteristic polynomial of A − L C is s^(p+1) + l_ξ s^p + … + l_(p−1): compare its
    # coefficients with the expanded desired polynomial (exact, no root conditioning issue) …
    np.testing.assert_allclose(
        np.poly(error_matrix(gains)), np.real(np.poly(expected)), rtol=1e-9, atol=1e-9
    )
    # … and the eigenvalues of the companion matrix with the requested poles. Repeated roots
    # of multiplicity m split by ~ |s| ε^(1/m): tolerance accordingly.
    eig = np.linalg.eigvals(error_matrix(gains))
    assert_same_roots(eig, expected, rtol=split_tolerance(expected), atol=1e-9)
    # The poles the core reports are the requested ones.
    reported = np.array([complex(re, im) for re, im in d["poles"]])
    assert_same_roots(reported, expected, rtol=1e-9, atol=1e-9)


def chain_transition(n: int, ts: float) -> np.ndarray:
    """e^{A T} of the integrator chain, by scipy.linalg.expm (independent of the core)."""
    return scipy.linalg.expm(np.diag(np.ones(n - 1), k=1) * ts)


@pytest.mark.parametrize("p", range(1, 7))
@pytest.mark.parametrize("zeta,wn,pd", [(1.5, 5.0, 130.0), (1.0, 2.0, 20.0), (0.6, 3.0, 15.0)])
@pytest.mark.parametrize("ts", [0.005, 0.001])
def test_exact_discrete_poles_are_exp_s_ts(p, zeta, wn, pd, ts):
    d = omniadrc.design_observer_gains(p, zeta, wn, pd, ts=ts)
    n = p + 1
    ld = np.array(d["discrete"])
    assert ld.shape == (n,)
    phi = chain_transition(n, ts)
    c = np.eye(n)[0]
    oracle = phi - np.outer(ld, c)
    expected_z = np.exp(desired_poles(p, zeta, wn, pd) * ts)
    # Characteristic polynomial of Φ − L_d C against Π (z − e^{s_k T}): well conditioned.
    np.testing.assert_allclose(np.poly(oracle), np.real(np.poly(expected_z)), rtol=0, atol=1e-9)
    # Eigenvalues, as a multiset (repeated poles split as ε^(1/m)).
    assert_same_roots(
        np.linalg.eigvals(oracle), expected_z, rtol=0, atol=split_tolerance(expected_z)
    )
    # The core's own error transition matrix is the same matrix (f32 sample time rounding only).
    core = np.asarray(d["error_transition"])
    assert core.shape == (n, n)
    np.testing.assert_allclose(core, oracle, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(
        np.poly(core), np.real(np.poly(expected_z)), rtol=0, atol=1e-6
    )


@pytest.mark.parametrize("p", range(1, 7))
def test_euler_is_forward_euler_of_the_continuous_observer(p):
    ts = 0.005
    d = omniadrc.design_observer_gains(p, 1.0, 2.0, 20.0, ts=ts, discretization="euler")
    gains = np.array(d["continuous"])
    np.testing.assert_allclose(d["discrete"], ts * gains, rtol=1e-12)
    expected = np.eye(p + 1) + ts * error_matrix(gains)
    np.testing.assert_allclose(d["error_transition"], expected, rtol=1e-6, atol=1e-12)


def test_paper_gains_are_not_the_printed_l1():
    """The paper prints 422500 as L1: that is the gain of the last extended state."""
    d = omniadrc.design_observer_gains(**PAPER_SIMULATION)
    assert d["continuous"][0] == pytest.approx(275)
    assert d["continuous"][-1] == pytest.approx(422500)


@pytest.mark.parametrize("p", [2, 3, 4, 5])
@pytest.mark.parametrize("discretization", ["exact", "euler"])
def test_disturbance_estimate_converges_to_polynomial_disturbance(p, discretization):
    """Plant ξ̇ = R(ψ)U + F(t), F polynomial of degree < p: ρ̂0 → F, ρ̂1 → F'."""
    ts = 0.001
    obs = omniadrc.ExtendedStateObserver(p, 1.0, 10.0, 40.0, ts, discretization)
    n = 4000
    t = np.arange(n) * ts
    deg = p - 1
    # F_j(t) = Σ c_jk t^k / k! with small coefficients, so the pose stays moderate.
    coeffs = np.array(
        [[0.3, -0.2, 0.1], [0.2, 0.1, -0.05], [0.05, -0.04, 0.02], [0.01, 0, 0],
         [0.005, 0.002, -0.001]]
    )
    coeffs = coeffs[: deg + 1]

    def force(tt):
        return sum(coeffs[k] * tt**k / math.factorial(k) for k in range(deg + 1))

    def force_rate(tt):
        return sum(coeffs[k] * tt ** (k - 1) / math.factorial(k - 1) for k in range(1, deg + 1))

    u_body = np.array([0.1, -0.05, 0.8])  # body command, held
    u = np.tile(u_body, (n, 1))

    def rhs(tt, s):
        c, sn = math.cos(s[2]), math.sin(s[2])
        r = np.array([c * u_body[0] - sn * u_body[1], sn * u_body[0] + c * u_body[1], u_body[2]])
        return r + force(tt)

    # True pose by scipy (independent of the core): one extra sample for t_(k+1).
    sol = scipy.integrate.solve_ivp(
        rhs, (0.0, n * ts), [0.1, -0.2, 0.3], t_eval=np.arange(n + 1) * ts,
        rtol=1e-11, atol=1e-12, method="DOP853",
    )
    pose = sol.y.T
    measured = pose[:n].copy()
    measured[:, 2] = np.vectorize(omniadrc.wrap_angle)(measured[:, 2])  # motion capture wraps ψ
    out = obs.update_many(measured, u)
    # The update at row k uses y_k and yields the estimate for t_(k+1).
    est = out["disturbance_estimate"]
    t_next = t + ts
    tail = slice(n - 500, n)
    truth = np.array([force(tt) for tt in t_next[tail]])
    scale = np.max(np.abs(truth)) + 1e-3
    tol = 0.02 if discretization == "exact" else 0.05
    assert np.max(np.abs(est[tail] - truth)) < tol * scale
    if p >= 2 and deg >= 1:
        rate = np.array([force_rate(tt) for tt in t_next[tail]])
        ext1 = out["extended_states"][tail, 1, :]
        assert np.max(np.abs(ext1 - rate)) < 0.1 * (np.max(np.abs(rate)) + 1e-2)
    # ψ̂ continuous: the estimate follows the unwrapped heading (ψ grows past π here).
    assert pose[-1, 2] > math.pi
    np.testing.assert_allclose(out["pose_estimate"][tail], pose[n - 499 : n + 1], atol=5e-3)


def test_prediction_exact_for_polynomial_extended_states():
    """F̂(t+τ) = Σ ρ̂i τ^i/i!: after initialise, the observer's prediction of ρ̂ = 0 is 0, and
    with a converged cubic it is the Taylor polynomial (checked on a constant)."""
    obs = omniadrc.ExtendedStateObserver(3, 1.0, 10.0, 40.0, 0.001)
    obs.initialize([0, 0, 0])
    np.testing.assert_allclose(obs.predict_disturbance(0.5), [0, 0, 0])
    # Constant disturbance F = c: after convergence the prediction equals c for any horizon.
    c = np.array([0.2, -0.1, 0.05])
    n = 4000
    t = np.arange(n) * 0.001
    pose = np.outer(t, c)
    obs.update_many(pose, np.zeros((n, 3)))
    for tau in (0.0, 0.3, 1.0):
        np.testing.assert_allclose(obs.predict_disturbance(tau), c, atol=2e-3)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(order=0, zeta=1, wn=2, pd=20),
        dict(order=7, zeta=1, wn=2, pd=20),
        dict(order=3, zeta=0, wn=2, pd=20),
        dict(order=3, zeta=1, wn=0, pd=20),
        dict(order=3, zeta=1, wn=-1, pd=20),
        dict(order=3, zeta=1, wn=2, pd=-20),
        dict(order=3, zeta=1, wn=2, pd=float("nan")),
        dict(order=3, zeta=1, wn=2, pd=20, ts=0.0),
        dict(order=3, zeta=1, wn=2, pd=20, ts=-1.0),
        dict(order=3, zeta=1, wn=2, pd=20, ts=0.005, discretization="tustin"),
    ],
)
def test_bad_designs_are_value_errors(kwargs):
    with pytest.raises(ValueError):
        omniadrc.design_observer_gains(**kwargs)


def test_bad_types_are_type_errors():
    with pytest.raises(TypeError):
        omniadrc.design_observer_gains("3", 1, 2, 20)
    with pytest.raises(TypeError):
        omniadrc.design_observer_gains(3.0, 1, 2, 20)
