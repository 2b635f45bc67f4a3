"""The stepped simulated robot (``SimWorld``) is the simulator's own plant: a closed loop
through it, with the core controller, reproduces ``simulate`` exactly."""

from __future__ import annotations

import pytest

from omniadrc import _native as n
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario


def _controller(sc):
    o, c, lim = sc["observer"], sc["controller"], sc["limits"]
    limits = n.VelocityLimits(lim["max_vx"], lim["max_vy"], lim["max_w"], lim["max_wheel_speed"])
    ctrl = n.Controller(
        c["kind"], n.Reference.paper_experiment(), order=o["order"], zeta=o["damping"],
        wn=o["natural_frequency"], pd=o["extra_pole"], ts=sc["run"]["sample_time"],
        tau=c["delay"], k=c["tracking_gain"], discretization=o["discretization"], limits=limits,
    )
    ctrl.reset(sc["estimator"]["initial_estimate"] or sc["plant"]["initial_pose"])
    return ctrl


@pytest.mark.parametrize("scenario", ["paper-experiment", "paper-experiment-disturbed"])
def test_lockstep_world_reproduces_simulate(scenario):
    base = load_scenario(scenario)
    # The board imposes a constant delay in its delay line: the plant's own delay model (the
    # disturbed scenario's jitter) is not part of the lockstep world.
    base.get("plant", {}).pop("delay", None)
    sc = validate_scenario(apply_overrides(base, tau=0.2, duration=12))
    world = n.SimWorld(sc)
    ctrl = _controller(sc)
    while not world.done:
        out = ctrl.step(world.time, world.measure())
        world.advance(list(out["applied"]))
    ours, ref = world.metrics(), n.simulate(sc)["metrics"]
    for key in ("rmse", "iae", "peak", "rmse_steady"):
        assert ours[key] == ref[key], key
    assert ours["horizon_s"] == ref["horizon_s"] and ours["diverged"] == ref["diverged"]


def test_world_steps_and_guards():
    sc = validate_scenario(apply_overrides(load_scenario("paper-experiment"), duration=1))
    w = n.SimWorld(sc)
    assert w.steps == 200 and w.k == 0 and w.time == 0.0
    w.measure()
    with pytest.raises(ValueError, match="twice"):
        w.measure()
    assert w.advance([0.1, 0.0, 0.0])
    assert w.k == 1 and list(w.pose) != list(sc["plant"]["initial_pose"])
    assert set(w.metrics()) >= {"rmse", "iae", "peak", "rmse_steady", "diverged", "horizon_s"}
