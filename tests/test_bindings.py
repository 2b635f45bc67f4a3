"""The bindings of kinematics, delay line, references, controllers and Proposition 1."""

from __future__ import annotations

import math

import numpy as np
import pytest

import omniadrc


@pytest.fixture
def kin():
    return omniadrc.OmniKinematics(0.03, 0.15)


def test_kinematics_round_trip_and_special_motions(kin):
    rng = np.random.default_rng(1)
    for u in rng.normal(size=(50, 3)):
        np.testing.assert_allclose(kin.body_velocity(kin.wheel_speeds(u)), u, atol=1e-5)
    # Pure rotation: three equal wheel speeds L W / r.
    w = kin.wheel_speeds([0.0, 0.0, 2.0])
    np.testing.assert_allclose(w, [0.15 * 2.0 / 0.03] * 3, rtol=1e-6)
    # Along the third wheel's axle (body y): wheel 3 stands still.
    w = kin.wheel_speeds([0.0, 0.3, 0.0])
    assert abs(w[2]) < 1e-6 and abs(w[0]) > 1.0


def test_kinematics_rejects_bad_geometry():
    for args in [(0.0, 0.15), (0.03, -1.0), (0.03, 0.15, math.pi / 2), (float("nan"), 0.1)]:
        with pytest.raises(ValueError):
            omniadrc.OmniKinematics(*args)


def test_saturation(kin):
    lim = omniadrc.VelocityLimits.paper_experiment()
    np.testing.assert_allclose(lim.saturate([1.0, -1.0, 10.0], kin), [0.4, -0.4, 3.5], rtol=1e-6)
    np.testing.assert_allclose(lim.saturate([float("nan"), 0, 0], kin), [0, 0, 0])
    wheel = omniadrc.VelocityLimits(max_wheel_speed=5.0)
    out = wheel.saturate([0.0, 0.0, 3.0], kin)
    assert np.max(np.abs(kin.wheel_speeds(out))) == pytest.approx(5.0, rel=1e-5)
    with pytest.raises(ValueError):
        omniadrc.VelocityLimits(max_vx=-1.0)


def test_delay_line_returns_what_was_pushed_d_samples_ago():
    line = omniadrc.DelayLine()
    assert omniadrc.DelayLine.CAPACITY == omniadrc.HOST_DELAY_CAPACITY
    for k in range(100):
        line.push([k, -k, 0.5 * k])
    for d in (0, 1, 17, 99):
        k = 99 - d
        np.testing.assert_array_equal(line.get(d), [k, -k, 0.5 * k])
    np.testing.assert_array_equal(line.get(150), [0, 0, 0])  # before the first push: fill
    np.testing.assert_array_equal(line.recent(3)[:, 0], [97, 98, 99])
    with pytest.raises(ValueError):
        line.get(omniadrc.DelayLine.CAPACITY)
    assert omniadrc.delay_samples(0.2, 0.005) == 40
    with pytest.raises(ValueError):
        omniadrc.delay_samples(100.0, 0.005)
    with pytest.raises(ValueError):
        omniadrc.delay_samples(-0.1, 0.005)


def test_wrap_angle():
    assert omniadrc.wrap_angle(math.pi) == pytest.approx(math.pi)
    assert omniadrc.wrap_angle(-math.pi) == pytest.approx(math.pi)
    a = np.linspace(-50, 50, 1001)
    w = omniadrc.wrap_angle(a)
    assert w.shape == a.shape
    assert np.all(w > -math.pi - 1e-6) and np.all(w <= math.pi + 1e-6)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-4)
    assert math.isnan(omniadrc.wrap_angle(float("inf")))


@pytest.mark.parametrize(
    "ref",
    [
        omniadrc.Reference.paper_simulation(),
        omniadrc.Reference.paper_experiment(),
        omniadrc.Reference.ellipse(1.0, 0.5, 0.3, center_x=0.2, heading="tangent"),
        omniadrc.Reference.figure_eight(0.8, 0.4, 0.2, heading=0.5),
        omniadrc.Reference.lissajous(1.0, 0.7, 0.3, 0.5, phase_x=0.1),
    ],
)
def test_reference_velocity_is_the_derivative(ref):
    t = np.linspace(0.0, 30.0, 3001)
    pose, vel = ref.sample_many(t)
    assert pose.shape == vel.shape == (t.size, 3)
    # ψ* continuous (unwrapped) along the series.
    assert np.max(np.abs(np.diff(pose[:, 2]))) < 0.5
    # Central differences of the (f32) pose against the analytic velocity.
    fd = (pose[2:] - pose[:-2]) / (t[2:] - t[:-2])[:, None]
    np.testing.assert_allclose(fd, vel[1:-1], atol=2e-3 * (1 + np.max(np.abs(vel))))
    p0, v0 = ref.sample(0.0)
    np.testing.assert_allclose(p0[:2], pose[0, :2], atol=1e-6)


def test_paper_curves():
    p, _ = omniadrc.Reference.paper_simulation().sample(5.0)
    assert p[0] == pytest.approx(2 * math.cos(math.pi * 5 / 20), abs=1e-5)
    assert p[1] == pytest.approx(math.sin(math.pi * 5 / 10), abs=1e-5)
    p, _ = omniadrc.Reference.paper_experiment().sample(3.0)
    assert p[0] == pytest.approx(0.5 * math.cos(2 * math.pi * 3 / 25), abs=1e-5)
    assert p[1] == pytest.approx(0.5 * math.sin(4 * math.pi * 3 / 25), abs=1e-5)
    assert p[2] == 0.0
    p, v = omniadrc.Reference.constant([1, 2, 3]).sample(7.0)
    np.testing.assert_allclose(p, [1, 2, 3])
    np.testing.assert_allclose(v, [0, 0, 0])


@pytest.mark.parametrize("kind", ["proposed", "no-prediction", "state-predictor", "sub-predictors"])
def test_zero_delay_feedforward_reproduces_the_reference(kind):
    """τ = 0, no disturbance, ξ(0) = ξ*(0): integrating the commands follows ξ* closely."""
    ref = omniadrc.Reference.paper_experiment()
    ts = 0.005
    c = omniadrc.Controller(kind, ref, ts=ts, tau=0.0, limits=omniadrc.VelocityLimits.unlimited())
    p0, _ = ref.sample(0.0)
    c.reset(p0)
    n = 2000
    commands = np.zeros((n, 3))
    pose = p0.copy()
    for k in range(n):
        commands[k] = c.step(k * ts, pose)["command"]
        pose = omniadrc.integrate_plant(pose, commands[k : k + 1], ts)[-1]
    path = omniadrc.integrate_plant(p0, commands, ts)
    ref_pose, _ = ref.sample_many(np.arange(n + 1) * ts)
    err = path - ref_pose
    assert np.max(np.abs(err[:, :2])) < 2e-3
    assert np.max(np.abs(err[:, 2])) < 2e-3


def test_delayed_loop_with_constant_disturbance_converges():
    """τ = 0.2 s and F = const: the proposed scheme's error goes to ~0 (plant in the test)."""
    ref = omniadrc.Reference.paper_experiment()
    ts = 0.005
    tau = 0.2
    d = round(tau / ts)
    c = omniadrc.Controller("proposed", ref, ts=ts, tau=tau, k=1.5)
    assert c.delay_samples == d
    force = np.array([0.03, -0.02, 0.01])
    x = np.array([0.52, 0.02, 0.05])
    c.reset(x)
    sent = [np.zeros(3)] * d
    errs = []
    for k in range(6000):
        t = k * ts
        out = c.step(t, x)
        sent.append(out["command"])
        u = sent[-1 - d]  # what the plant receives now
        np.testing.assert_allclose(out["applied"], u, atol=1e-6)
        c_, s_ = math.cos(x[2]), math.sin(x[2])
        x = x + ts * (np.array([c_ * u[0] - s_ * u[1], s_ * u[0] + c_ * u[1], u[2]]) + force)
        errs.append(x - ref.sample(t + ts)[0])
    errs = np.array(errs)
    assert np.max(np.abs(errs[-1000:, :2])) < 5e-3
    assert np.max(np.abs(errs[:500, :2])) > 5e-3  # it had something to correct
    # The disturbance estimate converged to F.
    np.testing.assert_allclose(out["disturbance_estimate"], force, atol=3e-3)


def test_controller_configuration_errors():
    with pytest.raises(ValueError, match="kind"):
        omniadrc.Controller("pid")
    with pytest.raises(ValueError):
        omniadrc.Controller(tau=50.0)
    with pytest.raises(ValueError):
        omniadrc.Controller(k=-1.0)
    with pytest.raises(ValueError):
        omniadrc.Controller(order=0)
    with pytest.raises(ValueError):
        omniadrc.Controller("sub-predictors", tau=0.1, stages=3)  # 20 samples, 3 stages
    with pytest.raises(ValueError):
        omniadrc.Controller("proposed", stages=2)
    with pytest.raises(TypeError):
        omniadrc.Controller(k="fast")
    c = omniadrc.Controller("sub-predictors", tau=0.5)
    assert c.stages == 5
    with pytest.raises(ValueError):
        c.step(0.0, [1.0, 2.0])


@pytest.mark.parametrize("p", range(1, 7))
def test_proposition1_matrix_against_numpy(p):
    zeta, wn, pd, k = 1.0, 2.0, 20.0, 1.5
    a = omniadrc.closed_loop_matrix(p, zeta, wn, pd, k)
    gains = np.array(omniadrc.design_observer_gains(p, zeta, wn, pd)["continuous"])
    n = p + 1
    # Independent construction: observer error companion block and the tracking row.
    oracle = np.zeros((n + 1, n + 1))
    oracle[:n, :n] = np.diag(np.ones(n - 1), k=1)
    oracle[:n, 0] = -gains
    oracle[n, 0] = gains[0]
    oracle[n, n] = -k
    np.testing.assert_allclose(a, oracle)
    expected = np.sort_complex(np.linalg.eigvals(oracle))
    core = np.sort_complex(omniadrc.closed_loop_eigenvalues(p, zeta, wn, pd, k))
    np.testing.assert_allclose(core.real, expected.real, atol=0.05 * pd)
    assert np.all(core.real < 0)
    assert omniadrc.is_hurwitz(p, zeta, wn, pd, k)
    assert not omniadrc.is_hurwitz(p, zeta, wn, pd, -k)


def test_simulate_refuses_a_series_that_cannot_fit_in_memory():
    with pytest.raises(ValueError, match="run.duration"):
        omniadrc.simulate({"run": {"duration": 1e12}})
    with pytest.raises(ValueError, match=r"scenarios\[0\]"):
        omniadrc.simulate_batch([{"run": {"duration": 1e12}}], metrics_only=False)


def test_simulate_batch_matches_single_runs_and_is_deterministic():
    base = omniadrc.load_scenario("paper-experiment-disturbed")
    scenarios = [
        omniadrc.apply_overrides(base, tau=tau, duration=3.0) for tau in (0.0, 0.1, 0.2)
    ]
    batch = omniadrc.simulate_batch(scenarios)
    again = omniadrc.simulate_batch(scenarios)
    assert batch == again
    for s, m in zip(scenarios, batch, strict=True):
        assert omniadrc.simulate(s)["metrics"] == m
    full = omniadrc.simulate_batch(scenarios[:1], metrics_only=False)[0]
    assert full["pose"].shape == (600, 3) and full["t"].shape == (600,)
    np.testing.assert_allclose(
        full["error"][:, :2], full["pose"][:, :2] - full["reference"][:, :2]
    )
    with pytest.raises(ValueError, match=r"scenarios\[1\].*observer\.order"):
        omniadrc.simulate_batch([{}, {"observer": {"order": 9}}])
    with pytest.raises(TypeError):
        omniadrc.simulate_batch(5)


def test_largest_tracked_delay_binding():
    s = omniadrc.apply_overrides(omniadrc.load_scenario("paper-experiment"), duration=10.0)
    r = omniadrc.largest_tracked_delay(
        s, "no-prediction", {"kind": "grid", "delays": [0.0, 0.1, 0.2]},
        {"max_steady_position_rmse": 0.05},
    )
    assert r["controller"] == "no-prediction"
    assert [t["delay"] for t in r["trials"]] == [0.0, 0.1, 0.2]
    tracked = [t["tracked"] for t in r["trials"]]
    if all(tracked):
        assert r["largest_tracked_delay"] == 0.2 and r["first_failed_delay"] is None
    with pytest.raises(ValueError, match="controller"):
        omniadrc.largest_tracked_delay(s, "pid")
    with pytest.raises(ValueError, match="search"):
        omniadrc.largest_tracked_delay(s, "proposed", {"kind": "grid", "delays": []})


def test_tracking_metrics_match_direct_computation():
    # Independent oracle: RMSE, IAE (rectangle rule) and peak written out in numpy.
    rng = np.random.default_rng(3)
    e = rng.normal(scale=[0.01, 0.02, 0.05], size=(500, 3))
    m = omniadrc._native.tracking_metrics(e, 0.005)
    for j, axis in enumerate(("x", "y", "psi")):
        assert m["rmse"][axis] == pytest.approx(np.sqrt(np.mean(e[:, j] ** 2)), rel=1e-5)
        assert m["iae"][axis] == pytest.approx(np.sum(np.abs(e[:, j])) * 0.005, rel=1e-5)
        assert m["peak"][axis] == pytest.approx(np.max(np.abs(e[:, j])), rel=1e-6)
    assert m["samples"] == 500
    with pytest.raises(ValueError, match="shape"):
        omniadrc._native.tracking_metrics(np.zeros((4, 2)), 0.005)
    with pytest.raises(ValueError, match="sample_time"):
        omniadrc._native.tracking_metrics(e, 0.0)


@pytest.mark.parametrize("name, overrides", [
    ("lab-disturbed", {"error_prediction": "in-flight", "command_filter": 30.0,
                       "predictor_oscillator": 0.3}),
    ("lab-disturbed", {}),
    ("paper-experiment-disturbed", {"controller": "no-prediction"}),
    ("unknown-delay", {}),
])
def test_a_controller_from_a_scenario_steps_exactly_as_the_simulator(name, overrides):
    """``Controller.from_scenario``: fed the measurements of a ``simulate`` run, step by step,
    it sends the run's commands bit for bit (automatic or oscillator predictor, command
    filter, blended start, the paper's initial estimate, a baseline, a delay learnt online);
    a host script driving its own robot gets the simulator's controller."""
    from omniadrc import _native
    from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

    s = validate_scenario(apply_overrides(load_scenario(name), duration=4.0, **overrides))
    run = _native.simulate(s)
    c = omniadrc.Controller.from_scenario(s)
    assert c.kind == s["controller"]["kind"]
    assert c.ts == pytest.approx(s["run"]["sample_time"], rel=1e-6)
    assert c.tau == pytest.approx(s["controller"]["delay"])
    dropouts = 0
    for k, t in enumerate(run["t"]):
        m = run["measured"][k]
        dropouts += bool(np.isnan(m[0]))
        out = c.step(float(t), None if np.isnan(m[0]) else m)
        assert np.array_equal(out["command"], run["command"][k]), k
        assert out["delay_estimate"] == pytest.approx(run["delay_estimate"][k], abs=1e-7), k
    assert len(run["t"]) == 800
    if s.get("measurement", {}).get("dropout_probability", 0.0) > 0:
        assert dropouts > 0  # the steps without a measurement were stepped too


def test_the_keyword_controller_takes_the_error_prediction_and_the_command_filter():
    """The keywords ``error_prediction`` and ``command_filter`` give the controller that
    ``simulate`` runs with those settings, bit for bit; they are refused for the baselines
    and for bad values, naming the setting."""
    from omniadrc import _native
    from omniadrc.scenario import load_scenario, validate_scenario

    s = load_scenario("paper-experiment")
    s.pop("estimator")  # the keyword controller starts at the first measurement
    s["controller"].update(tracking_gain=4.0, delay=0.3, error_prediction="in-flight",
                           command_filter=30.0)
    s["run"]["duration"] = 3.0
    run = _native.simulate(validate_scenario(s))
    c = omniadrc.Controller("proposed", tau=0.3, order=5, k=4.0, error_prediction="in-flight",
                            command_filter=30.0)
    plain = omniadrc.Controller("proposed", tau=0.3, order=5, k=4.0)
    assert (c.error_prediction, c.command_filter) == ("in-flight", 30.0)
    assert (plain.error_prediction, plain.command_filter) == ("exponential", 0.0)
    differs = False
    for k, t in enumerate(run["t"]):
        out = c.step(float(t), run["measured"][k])
        assert np.array_equal(out["command"], run["command"][k]), k
        differs |= not np.array_equal(plain.step(float(t), run["measured"][k])["command"],
                                      out["command"])
    assert differs
    for bad, match in ((dict(error_prediction="later"), "error_prediction"),
                       (dict(command_filter=-1.0), "command filter"),
                       (dict(command_filter=float("nan")), "command filter")):
        with pytest.raises(ValueError, match=match):
            omniadrc.Controller("proposed", tau=0.3, **bad)
    for kind in ("no-prediction", "state-predictor", "sub-predictors"):
        with pytest.raises(ValueError, match="proposed controller only"):
            omniadrc.Controller(kind, tau=0.3, command_filter=30.0)
        with pytest.raises(ValueError, match="proposed controller only"):
            omniadrc.Controller(kind, tau=0.3, error_prediction="in-flight")


def test_a_controller_from_a_scenario_refuses_what_only_a_simulation_has():
    from omniadrc.scenario import load_scenario

    s = load_scenario("unknown-delay")
    s["controller"]["delay_estimation"]["oracle"] = True
    with pytest.raises(ValueError, match=r"controller\.delay_estimation\.oracle"):
        omniadrc.Controller.from_scenario(s)
    s = load_scenario("lab-disturbed")
    s["controller"]["command_filter"] = -1.0
    with pytest.raises(ValueError, match=r"controller\.command_filter"):
        omniadrc.Controller.from_scenario(s)
