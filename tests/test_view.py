"""The Rerun view (``--view``/``--rrd``, the ``viz`` extra): a recording saved with ``--rrd`` is
read back with Rerun's own reader, and its entities, sample counts, times and values are
those of the run; a missing extra is one error line naming the install command."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from conftest import needs_emulator, run_cli
from omniadrc import _native, view
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

try:  # CI (make test) installs rerun-sdk; only a venv without the viz extra skips
    import pyarrow as pa  # rerun-sdk's own dependency
    from rerun.chunk import RrdReader
except ImportError:
    RrdReader = None
needs_rerun = pytest.mark.skipif(
    RrdReader is None, reason=f"rerun-sdk is not installed: {view.INSTALL}")

TS = 0.005
PLANE = ("plane/robot", "plane/robot/heading", "plane/trail", "plane/reference",
         "plane/estimate", "plane/measured")
SERIES = (
    [f"series/error/{a}" for a in view.AXES]
    + [f"series/command/{a}/{k}" for a in view.COMMAND_AXES for k, _ in view.COMMAND_KINDS]
    + [f"series/disturbance/{a}/predicted" for a in view.AXES]
)
LINK = [f"series/link/{name}" for name, _ in view.LINK_COUNTERS] + [
    "series/link/rtt_ms", "series/link/missing_replies"]


def read_rrd(path) -> tuple[dict[str, dict[str, np.ndarray]], set[str]]:
    """The temporal rows of each entity of an RRD file (``time`` in s, ``step``, ``values``:
    its last data column, one row per sample) and the entities logged static."""
    rows: dict[str, dict[str, list]] = {}
    static: set[str] = set()
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        if chunk.is_static:
            static.add(entity)
            continue
        batch = chunk.to_record_batch()
        r = rows.setdefault(entity, {"time": [], "step": [], "values": []})
        if "time" in batch.schema.names:
            ns = batch.column("time").cast(pa.int64()).to_numpy()
            r["time"] += list(ns * 1e-9)
        if "step" in batch.schema.names:
            r["step"] += batch.column("step").to_pylist()
        r["values"] += batch.column(batch.schema.names[-1]).to_pylist()
    out = {}
    for entity, r in rows.items():
        order = np.argsort(r["time"], kind="stable") if r["time"] else slice(None)
        out[entity] = {k: np.asarray(v, dtype=object)[order] for k, v in r.items() if v}
    return out, static


def _scalars(values: np.ndarray) -> np.ndarray:
    return np.array([v[0] for v in values], dtype=float)


@needs_rerun
def test_simulate_rrd_holds_every_entity_once_per_step_with_the_runs_values(tmp_path):
    path = tmp_path / "sim.rrd"
    r = run_cli(["simulate", "--scenario", "paper-experiment-disturbed", "--duration", "1",
                 "--rrd", str(path)])
    assert r.returncode == 0, r.stderr
    assert f"rrd: {path}" in r.stdout
    rows, static = read_rrd(path)
    steps = 200
    expected = [*PLANE, *SERIES, *(f"series/disturbance/{a}/true" for a in view.AXES)]
    for entity in expected:
        assert entity in rows, entity
        assert len(rows[entity]["values"]) == steps, entity
        assert rows[entity]["time"] == pytest.approx(np.arange(steps) * TS, abs=1e-9), entity
        assert list(rows[entity]["step"]) == list(range(steps)), entity
    assert "plane/reference_path" in static
    # no delay estimate in this run: no delay entities
    assert not any(e.startswith("series/delay") for e in rows)
    # the values are the run's
    scenario = validate_scenario(apply_overrides(
        load_scenario("paper-experiment-disturbed"), duration=1.0))
    run = _native.simulate(scenario)
    assert _scalars(rows["series/error/x"]["values"]) == pytest.approx(run["error"][:, 0])
    assert _scalars(rows["series/command/w/unsaturated"]["values"]) == pytest.approx(
        run["command_unsaturated"][:, 2])
    robot = np.array([v[0] for v in rows["plane/robot"]["values"]], dtype=float)
    assert robot[:, :2] == pytest.approx(run["pose"][:, :2], abs=1e-6)  # stored as f32


@needs_rerun
def test_a_delay_estimate_in_the_result_becomes_two_series(tmp_path):
    scenario = validate_scenario(apply_overrides(
        load_scenario("paper-experiment"), duration=0.5, estimate_delay=True))
    run = dict(_native.simulate(scenario))
    n = len(run["t"])
    path = tmp_path / "delay.rrd"
    view.record_simulation(run, scenario, view=False, rrd=str(path), name="delay")
    rows, _ = read_rrd(path)
    for name, key in view.DELAY_KEYS:
        got = rows[f"series/delay/{name}"]
        assert len(got["values"]) == n
        assert _scalars(got["values"]) == pytest.approx(run[key])


@needs_rerun
@needs_emulator
def test_lockstep_stream_rrd_logs_each_step_and_the_link(tmp_path):
    path = tmp_path / "stream.rrd"
    r = run_cli(["stream", "--port", "emulator", "--link-model", "ideal", "--source", "sim",
                 "--duration", "0.5", "--no-status", "--json", "--rrd", str(path)])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    steps = 100
    assert out["steps"] == steps
    rows, static = read_rrd(path)
    for entity in (*PLANE, *SERIES, *LINK):
        assert entity in rows, entity
        assert len(rows[entity]["values"]) == steps, entity
        # the board's step k and the simulated robot's step k share one time, k·T_s
        assert rows[entity]["time"] == pytest.approx(np.arange(steps) * TS, abs=1e-9), entity
    assert "plane/reference_path" in static
    rtt = _scalars(rows["series/link/rtt_ms"]["values"])
    assert np.all(rtt > 0) and np.all(np.isfinite(rtt))
    assert _scalars(rows["series/link/rejected"]["values"]).max() == out["link"]["rejected"]
    events = [v[0] for v in rows["events"]["values"]]
    assert any(e.startswith("armed") for e in events)
    assert any(e.startswith("started") for e in events)


@needs_rerun
@needs_emulator
def test_live_stream_rrd_shows_the_measured_pose_and_the_boards_error(tmp_path):
    pytest.importorskip("motioncapture", reason="pip install 'omniadrc[mocap]'")
    path = tmp_path / "mocap.rrd"
    r = run_cli(["stream", "--port", "emulator", "--link-model", "ideal", "--source", "mocap",
                 "--system", "mock", "--duration", "1", "--no-status", "--json",
                 "--rrd", str(path)])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    rows, _ = read_rrd(path)
    # one row per running step the board answered (the metrics' steps), the robot being the
    # measured pose sent for it. A real-time second: about 190 steps on an idle machine, 2 to 15
    # seen with four to eight mutation-testing workers loading two cores (the emulator's start
    # takes the second); the rows must match whatever came, and something must have.
    assert out["steps"] >= 1
    for entity in ("plane/estimate", "plane/robot", "series/error/x", "series/link/rtt_ms"):
        assert len(rows[entity]["values"]) == out["steps"], entity
    err = _scalars(rows["series/error/x"]["values"])
    assert np.sqrt(np.mean(err**2)) == pytest.approx(out["rmse"]["x"], rel=1e-5)


@needs_rerun
def test_a_logging_error_is_reported_once_and_the_session_goes_on(tmp_path, capsys):
    scenario = validate_scenario(load_scenario("paper-experiment"))
    rec = view.Recording("broken", view=False, rrd=str(tmp_path / "x.rrd"), stream=True,
                         path=view.reference_path(scenario))
    live = view.LiveView(rec, scenario, truth=False)
    running = _native.STATE_FLAGS["running"]
    live.telemetry({"counters": {}, "state_flags": running}, None, 0)  # no "step": KeyError
    live.telemetry({"counters": {}, "state_flags": running}, None, 0)
    live.event(0.0, 0.0, "armed", "")
    live.close()
    err = capsys.readouterr().err
    assert err.count("omniadrc: view: logging failed") == 1
    assert "the session goes on without the view" in err
    assert live.failed is not None


@pytest.mark.parametrize("command", [
    ["simulate", "--duration", "0.1"],
    ["stream", "--port", "emulator", "--source", "sim", "--duration", "0.1", "--no-status"],
])
@pytest.mark.parametrize("option", [["--rrd", "out.rrd"], ["--view"]])
def test_without_the_extra_one_line_names_the_install_command(
    command, option, tmp_path, monkeypatch
):
    # An import of rerun fails as it does where rerun-sdk is not installed.
    monkeypatch.setitem(sys.modules, "rerun", None)
    monkeypatch.chdir(tmp_path)
    r = run_cli([*command, *option])
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith(f"omniadrc {command[0]}: error: ")
    assert "pip install 'omniadrc[viz]'" in lines[0]
    assert r.stdout == "" and not (tmp_path / "out.rrd").exists()


@needs_rerun
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the display check is Linux's")
def test_view_without_a_display_says_so_at_once_and_points_at_rrd(tmp_path, monkeypatch):
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    r = run_cli(["simulate", "--duration", "0.1", "--view"])
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "no display" in r.stderr and "--rrd FILE" in r.stderr
