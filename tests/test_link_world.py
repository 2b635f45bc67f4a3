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


def _closed_loop(sc, world):
    ctrl = _controller(sc)
    while not world.done:
        out = ctrl.step(world.time, world.measure())
        world.advance(out["applied"])
    return world.metrics()


def _assert_same_metrics(ours, ref):
    for key in ("rmse", "iae", "peak", "rmse_steady"):
        assert ours[key] == ref[key], key
    assert ours["horizon_s"] == ref["horizon_s"] and ours["diverged"] == ref["diverged"]


@pytest.mark.parametrize("scenario", ["paper-experiment", "paper-experiment-disturbed"])
def test_held_world_reproduces_simulate_when_the_plant_delay_is_the_boards(scenario):
    base = load_scenario(scenario)
    base.get("plant", {}).pop("delay", None)
    sc = validate_scenario(apply_overrides(base, tau=0.2, duration=12))
    _assert_same_metrics(_closed_loop(sc, n.SimWorld(sc)), n.simulate(sc)["metrics"])


@pytest.mark.parametrize(
    "delay",
    [
        None,
        {"kind": "constant", "value": 0.23},
        {"kind": "jitter", "nominal": 0.21, "spread": 0.01},
        {"kind": "trace", "times": [0.0, 6.0], "delays": [0.2, 0.3]},
    ],
)
def test_lockstep_world_adds_the_plants_extra_delay_and_reproduces_simulate(delay):
    """The board's ``applied`` is U(t − τ_b); the world adds τ_plant − τ_b, so even with a
    mismatched, jittering or drifting plant delay the run is exactly ``simulate``'s."""
    sc = apply_overrides(load_scenario("paper-experiment-disturbed"), tau=0.2, duration=12)
    sc["plant"]["delay"] = delay
    sc = validate_scenario(sc)
    world = n.SimWorld(sc, 40)
    assert world.board_delay_samples == 40
    ref = n.simulate(sc)["metrics"]
    _assert_same_metrics(_closed_loop(sc, world), ref)
    if delay is not None:
        # Applying the board's command at once (the plant's delay model ignored) differs.
        held = _closed_loop(sc, n.SimWorld(sc))
        assert held["rmse"] != ref["rmse"]


def test_lockstep_world_refuses_a_plant_delay_below_the_boards():
    sc = validate_scenario(load_scenario("paper-experiment-disturbed"))  # jitter ±5 ms at 0.1 s
    with pytest.raises(ValueError, match=r"plant\.delay.*0\.095 s.*0\.1 s \(20 samples\)"):
        n.SimWorld(sc, 20)
    n.SimWorld(sc, 19)  # 0.095 s: never negative


def test_sim_source_uses_the_boards_delay_and_names_the_option():
    from omniadrc.link.cli import _sim_plant_delay
    from omniadrc.link.sources import SimSource

    sc = validate_scenario(load_scenario("paper-experiment-disturbed"))
    with pytest.raises(ValueError, match="--plant-delay board"):
        SimSource(sc)
    board = _sim_plant_delay(sc, "board")
    assert board["plant"]["delay"] is None
    source = SimSource(board)
    assert source.world.board_delay_samples == 20 and source.extra_delay is None
    mismatch = validate_scenario(apply_overrides(load_scenario("paper-experiment"), tau=0.1))
    mismatch["plant"]["delay"] = {"kind": "constant", "value": 0.15}
    source = SimSource(validate_scenario(mismatch))
    assert "tau_plant(t) - 0.1 s" in source.extra_delay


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
