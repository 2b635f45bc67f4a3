"""Garbage in: the bindings raise ValueError or TypeError (or succeed), never anything else,
and never crash the interpreter."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import omniadrc

ALLOWED = (ValueError, TypeError)

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
anything = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    floats,
    st.text(max_size=5),
    st.lists(floats, max_size=5),
    st.lists(st.text(max_size=2), max_size=3),
    st.dictionaries(st.text(max_size=4), floats, max_size=3),
)
vectors = st.one_of(st.lists(floats, min_size=0, max_size=5), anything)


def calls(f, *args, **kwargs):
    try:
        f(*args, **kwargs)
    except ALLOWED:
        pass


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(order=anything, zeta=anything, wn=anything, pd=anything, ts=anything, disc=anything)
def test_design_observer_gains_garbage(order, zeta, wn, pd, ts, disc):
    calls(omniadrc.design_observer_gains, order, zeta, wn, pd, ts=ts, discretization=disc)


@settings(max_examples=200)
@given(
    order=st.integers(-3, 9), zeta=floats, wn=floats, pd=floats,
    ts=st.one_of(st.none(), floats), disc=st.sampled_from(["exact", "euler", "x"]),
)
def test_design_observer_gains_numbers(order, zeta, wn, pd, ts, disc):
    try:
        d = omniadrc.design_observer_gains(order, zeta, wn, pd, ts=ts, discretization=disc)
    except ValueError:
        return
    assert all(math.isfinite(g) for g in d["continuous"])
    assert len(d["continuous"]) == order + 1


@settings(max_examples=200)
@given(args=st.lists(anything, min_size=0, max_size=6))
def test_observer_constructor_garbage(args):
    calls(omniadrc.ExtendedStateObserver, *args)


@settings(max_examples=200)
@given(measured=st.one_of(st.none(), vectors), applied=vectors, horizon=anything, i=anything)
def test_observer_methods_garbage(measured, applied, horizon, i):
    obs = omniadrc.ExtendedStateObserver(3, 1.0, 2.0, 20.0, 0.005)
    calls(obs.update, measured, applied)
    calls(obs.predict_disturbance, horizon)
    calls(obs.extended_state, i)
    calls(obs.initialize, applied)
    assert obs.pose_estimate.shape == (3,)


@settings(max_examples=200)
@given(kind=anything, tau=anything, k=anything, order=anything, ts=anything, stages=anything)
def test_controller_garbage(kind, tau, k, order, ts, stages):
    calls(omniadrc.Controller, kind, tau=tau, k=k, order=order, ts=ts, stages=stages)


@settings(max_examples=150)
@given(t=anything, measured=st.one_of(st.none(), vectors))
def test_controller_step_garbage(t, measured):
    c = omniadrc.Controller("proposed", tau=0.1)
    try:
        out = c.step(t, measured)
    except ALLOWED:
        return
    assert out["command"].shape == (3,)
    # Saturation keeps the command finite and within the experiment limits whatever came in.
    assert np.all(np.isfinite(out["command"]))
    assert np.all(np.abs(out["command"]) <= np.array([0.4, 0.4, 3.5]) + 1e-6)


@settings(max_examples=150)
@given(a=anything, b=anything, c=anything)
def test_kinematics_delay_reference_garbage(a, b, c):
    calls(omniadrc.OmniKinematics, a, b, c)
    kin = omniadrc.OmniKinematics(0.03, 0.15)
    calls(kin.wheel_speeds, a)
    calls(kin.body_velocity, b)
    calls(omniadrc.VelocityLimits, a, b, c)
    line = omniadrc.DelayLine()
    calls(line.push, a)
    calls(line.get, b)
    calls(line.recent, c)
    calls(omniadrc.delay_samples, a, b)
    calls(omniadrc.wrap_angle, a)
    calls(omniadrc.Reference.constant, a)
    calls(omniadrc.Reference.ellipse, a, b, c)
    calls(omniadrc.Reference.circle, a, b, heading=c)
    ref = omniadrc.Reference.paper_simulation()
    calls(ref.sample, a)
    calls(ref.sample_many, b)
    calls(omniadrc.closed_loop_matrix, a, b, c, 2.0, 1.0)
    calls(omniadrc.is_hurwitz, 3, a, b, c, 1.0)


scenario_values = st.recursive(
    anything,
    lambda children: st.one_of(
        st.lists(children, max_size=3), st.dictionaries(st.text(max_size=6), children, max_size=3)
    ),
    max_leaves=8,
)
tables = st.sampled_from(
    ["robot", "reference", "observer", "controller", "limits", "plant", "estimator",
     "disturbance", "measurement", "run", "name"]
)


@settings(max_examples=200, deadline=None)
@given(
    table=tables,
    field=st.sampled_from(["order", "kind", "delay", "duration", "terms", "x", "pose",
                           "initial_pose", "tracking_gain", "substeps", "seed"]),
    value=scenario_values,
)
def test_scenario_garbage(table, field, value):
    scenario = {table: {field: value}, "run": {"duration": 0.05}}
    if table == "run":
        scenario["run"]["duration"] = 0.05
    calls(omniadrc.validate_scenario, scenario)
    calls(omniadrc.simulate, scenario)
    calls(omniadrc.simulate_batch, [scenario])


@settings(max_examples=100, deadline=None)
@given(obj=scenario_values)
def test_simulate_whole_garbage(obj):
    calls(omniadrc.simulate, obj)
    calls(omniadrc.simulate_batch, obj)
    calls(omniadrc.normalize_scenario, obj)
    calls(omniadrc.disturbance_preset, obj)
    calls(omniadrc.integrate_plant, obj, obj, 0.005)
