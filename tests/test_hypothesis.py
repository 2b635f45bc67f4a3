"""Garbage in: the bindings raise ValueError or TypeError (or succeed), never anything else,
and never crash the interpreter."""

from __future__ import annotations

import math

import numpy as np
import pytest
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
    """Calls ``f``; garbage may be refused, but only with ValueError or TypeError."""
    try:
        f(*args, **kwargs)
    except ALLOWED:
        pass


# The observer design's documented domain: p in 1..=6, ζ, ω_n, p_d finite and > 0, T_s finite
# and > 0 (or None), discretization "exact" or "euler". Values well inside it are accepted;
# values outside it are refused with ValueError (bad value) or TypeError (bad type).
BASE = {"order": 3, "zeta": 1.5, "wn": 5.0, "pd": 130.0, "ts": 0.005, "discretization": "exact"}
GOOD = {
    "order": st.integers(1, 6),
    "zeta": st.floats(0.05, 20.0), "wn": st.floats(0.05, 50.0), "pd": st.floats(0.1, 200.0),
    "ts": st.one_of(st.none(), st.floats(1e-4, 0.05)),
    "discretization": st.sampled_from(["exact", "euler"]),
}
not_a_number = st.one_of(st.none(), st.text(max_size=3), st.lists(floats, max_size=2),
                         st.booleans())
bad_positive = st.one_of(st.floats(max_value=0.0), st.just(math.nan), st.just(math.inf),
                         st.just(-math.inf))
BAD = {
    "order": st.one_of(st.integers(max_value=0), st.integers(min_value=7), st.floats(),
                       st.text(max_size=2), st.none()),
    "zeta": st.one_of(bad_positive, not_a_number.filter(lambda v: not isinstance(v, bool))),
    "wn": st.one_of(bad_positive, not_a_number.filter(lambda v: not isinstance(v, bool))),
    "pd": st.one_of(bad_positive, not_a_number.filter(lambda v: not isinstance(v, bool))),
    "ts": st.one_of(bad_positive, st.text(max_size=2), st.lists(floats, max_size=2)),
    "discretization": st.one_of(st.text(max_size=6).filter(lambda v: v not in ("exact", "euler")),
                                st.integers(), st.none()),
}


def _design(**kw):
    return omniadrc.design_observer_gains(
        kw["order"], kw["zeta"], kw["wn"], kw["pd"], ts=kw["ts"],
        discretization=kw["discretization"],
    )


@settings(max_examples=200, deadline=None)
@given(st.fixed_dictionaries(GOOD))
def test_design_observer_gains_accepts_its_whole_domain(kw):
    d = _design(**kw)
    p = kw["order"]
    assert len(d["continuous"]) == p + 1 and len(d["poles"]) == p + 1
    assert all(math.isfinite(g) and g > 0 for g in d["continuous"])
    # l_ξ = 2ζω_n + (p−1)p_d, the s^(p) coefficient of (s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)
    lead = 2 * kw["zeta"] * kw["wn"] + (p - 1) * kw["pd"]
    assert d["continuous"][0] == pytest.approx(lead, rel=1e-9)
    assert ("discrete" in d) == (kw["ts"] is not None)


@settings(max_examples=300, deadline=None)
@given(field=st.sampled_from(sorted(BAD)), data=st.data())
def test_design_observer_gains_refuses_each_value_outside_it(field, data):
    value = data.draw(BAD[field])
    with pytest.raises(ALLOWED):
        _design(**{**BASE, field: value})
    # the same argument set with that field valid again is accepted
    _design(**{**BASE, field: data.draw(GOOD[field])})


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(order=anything, zeta=anything, wn=anything, pd=anything, ts=anything, disc=anything)
def test_design_observer_gains_garbage(order, zeta, wn, pd, ts, disc):
    kw = {"order": order, "zeta": zeta, "wn": wn, "pd": pd, "ts": ts, "discretization": disc}
    in_domain = (
        isinstance(order, int) and not isinstance(order, bool) and 1 <= order <= 6
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                and v > 0 for v in (zeta, wn, pd))
        and (ts is None or (isinstance(ts, int | float) and not isinstance(ts, bool)
                            and math.isfinite(ts) and ts > 0))
        and disc in ("exact", "euler")
    )
    try:
        _design(**kw)
    except ALLOWED:
        # inside the domain only gains too large for f32 may be refused
        assert not in_domain or max(zeta, wn, pd) > 1e6 or (ts or 1) < 1e-6 or (ts or 0) > 1, kw
        return
    assert in_domain, kw


@settings(max_examples=200, deadline=None)
@given(field=st.sampled_from(["order", "zeta", "wn", "pd", "ts", "discretization"]),
       data=st.data())
def test_observer_constructor_refuses_what_the_design_refuses(field, data):
    base = {**BASE}
    args = lambda kw: (kw["order"], kw["zeta"], kw["wn"], kw["pd"], kw["ts"],  # noqa: E731
                       kw["discretization"])
    bad = data.draw(BAD[field] if field != "ts" else st.one_of(BAD["ts"], st.none()))
    with pytest.raises(ALLOWED):
        omniadrc.ExtendedStateObserver(*args({**base, field: bad}))
    good = data.draw(GOOD[field].filter(lambda v: v is not None))
    obs = omniadrc.ExtendedStateObserver(*args({**base, field: good}))
    assert obs.order == (good if field == "order" else 3)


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
