"""The host link against the emulated firmware (QEMU netduinoplus2): the closed loop in
lockstep, fault injection, the safety rules, the mock motion-capture source, logs and plots.

Skipped, with the reason, only when QEMU or the emulator image is missing (``make firmware``
builds the image; CI has both)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import EMULATOR_MISSING
from omniadrc import _native as n
from omniadrc.link.emulator import Emulator, EmulatorError
from omniadrc.link.faults import parse_faults
from omniadrc.link.serial_link import SerialLink
from omniadrc.link.session import Session, StreamOptions
from omniadrc.link.sources import SimSource
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

REASON = EMULATOR_MISSING
needs_emulator = pytest.mark.skipif(REASON is not None, reason=REASON or "")
FLAGS = n.STATE_FLAGS


def scenario(duration: float, tau: float = 0.2, name: str = "paper-experiment"):
    return validate_scenario(apply_overrides(load_scenario(name), tau=tau, duration=duration))


def stream(sc, faults: str = "", log=None):
    with Emulator() as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        try:
            session = Session(
                link, SimSource(sc), sc, StreamOptions(status=False), parse_faults(faults), log
            )
            result = session.run()
        finally:
            link.close()
    return result, session


def running_after(session, t_run: float) -> list[dict]:
    """Telemetry of poses sent after robot time ``t_run``."""
    start = session.run_start_us
    return [
        r["telemetry"] for seq, r in sorted(session.replies.items())
        if "telemetry" in r and session.pose_time_us.get(seq, 0) - start >= t_run * 1e6
        and r["telemetry"]["state_flags"] & FLAGS["running"]
    ]


def test_missing_image_is_a_clear_error(tmp_path):
    with pytest.raises(EmulatorError, match="make firmware|qemu-system-arm"):
        Emulator(image=tmp_path / "missing.elf")


@needs_emulator
def test_paper_experiment_through_the_emulated_firmware_matches_simulate():
    """60 s of robot time at tau = 0.2 s. The board runs the same core code in f32 from its
    configuration as received in f32 (gain design in f64 from those values): the metrics
    agree with ``simulate`` to a relative 1e-3 (seen: ~1e-6)."""
    sc = scenario(60.0)
    result, session = stream(sc)
    ref = n.simulate(sc)["metrics"]
    ours = result.metrics
    assert ours["horizon_s"] == ref["horizon_s"] == 60.0, session.events
    assert not ours["diverged"] and not ref["diverged"]
    for key in ("rmse", "iae", "peak", "rmse_steady"):
        for axis in ("x", "y", "psi"):
            assert ours[key][axis] == pytest.approx(ref[key][axis], rel=1e-3, abs=1e-7), (key, axis)
    assert result.link["missing_replies"] == 0 and result.link["rejected"] == 0
    assert result.timing["rtt_ms"]["n"] >= 12000


@needs_emulator
def test_corrupted_frames_are_rejected_counted_and_never_used():
    sc = scenario(10.0)
    result, session = stream(sc, "flip=1e-3,seed=11")
    link = result.link
    assert link["corrupted"] > 50
    # the board rejected exactly what its decoder (run on the host as a shadow) must reject
    assert link["rejected"] == link["expected_rejected"] >= link["corrupted"]
    assert link["corrupted_used"] == []
    assert link["missing_replies"] == 0
    m = result.metrics
    assert not m["diverged"]
    assert math.hypot(m["rmse"]["x"], m["rmse"]["y"]) < 0.1


@needs_emulator
def test_nan_infinite_out_of_range_duplicated_and_reordered_poses_are_never_used():
    sc = scenario(6.0)
    result, session = stream(sc, "nan=0.02,inf=0.02,range=0.02,dup=0.05,reorder=0.05,seed=4")
    link = result.link
    assert link["bad_poses_sent"] > 10 and link["duplicates_sent"] > 10 and link["reordered"] > 10
    # each bad pose is rejected by the board's gate, exactly as the host's copy of it expects,
    # unless its frame is refused before: a copy of it (duplicated), or the frame reordered
    # behind a newer one, fails the counter check of the link authentication (a replay)
    assert link["rejected_poses"] == link["expected_rejected_poses"]
    assert link["unauthenticated"] == link["expected_unauthenticated"] > 0
    assert link["rejected_poses"] + link["unauthenticated"] >= link["bad_poses_sent"]
    # The board refuses as stale exactly what its pose gate (the same Rust code, run on the
    # host over the frames sent) refuses: every duplicate, and every reordered frame that
    # arrives after a newer accepted one.
    assert link["duplicates_refused"] == link["expected_duplicates_refused"]
    assert link["duplicates_refused"] >= link["duplicates_sent"]
    assert link["corrupted_used"] == []
    assert not result.metrics["diverged"]


@needs_emulator
def test_occlusion_of_100_ms_is_ridden_through_and_longer_stops_safely():
    sc = scenario(6.0)
    result, session = stream(sc, "occlude=0.1@3")
    assert result.safety["board_disarmed_at_s"] is None
    after = running_after(session, 3.2)
    assert after and all(t["state_flags"] & FLAGS["armed"] for t in after)
    assert not result.metrics["diverged"]

    result, session = stream(sc, "occlude=0.3@3")
    assert result.safety["board_disarmed_at_s"] is not None
    assert running_after(session, 3.3) == []


@needs_emulator
def test_blackout_zero_command_within_50_ms_disarm_within_150_ms_and_stays_disarmed():
    """The board's safety reports (flag ``safety_report``) say when it zeroed and disarmed, on
    its own clock; the plant gets their zero command; a second blackout, with the board
    already disarmed, has nothing to measure (``None``, ``armed_at_start`` false)."""
    sc = scenario(5.0)
    result, session = stream(sc, "blackout=0.5@2,blackout=0.3@3.5")
    first, second = result.safety["blackouts"]
    assert first["armed_at_start"] and first["measured_by"] == "safety_report"
    # the rules act 2 ms early, on the host's clock carried by time-only frames 1 ms apart:
    # exactly, whatever the load of the machine
    assert first["zero_command_ms"] == 48.0
    assert first["disarm_ms"] == 148.0
    assert first["stayed_disarmed"]
    reports = session.safety_reports
    assert [bool(r["state_flags"] & FLAGS["armed"]) for r in reports] == [True, False]
    assert all(r["state_flags"] & FLAGS["zero_command"] for r in reports)
    assert all(r["applied"] == [0.0, 0.0, 0.0] for r in reports)
    # reports are never taken as a pose's answer
    assert all(
        not (r["telemetry"]["state_flags"] & FLAGS["safety_report"])
        for r in session.replies.values() if "telemetry" in r
    )
    # the plant got the reported zero command from the zero report on
    t = session.series["t"]
    applied = session.series["applied"]
    assert all(a == [0.0, 0.0, 0.0] for ti, a in zip(t, applied, strict=True) if ti >= 2.1)
    assert running_after(session, 2.5) == []
    assert second == {
        **second, "armed_at_start": False, "zero_command_ms": None, "disarm_ms": None,
        "measured_by": None, "stayed_disarmed": True,
    }


@needs_emulator
def test_lost_frames_do_not_shift_the_reference():
    """Dropped pose frames: the board's step index (t = k T_s) follows each pose's timestamp,
    not the number of poses it received, and tracking stays as good as without drops."""
    sc = scenario(8.0)
    result, session = stream(sc, "drop=0.03,seed=5")
    assert result.link["dropped"] > 20
    ts_us = round(sc["run"]["sample_time"] * 1e6)
    steps = [
        (round((session.pose_time_us[seq] - session.run_start_us) / ts_us), r["telemetry"]["step"])
        for seq, r in sorted(session.replies.items())
        if "telemetry" in r and r["telemetry"]["state_flags"] & FLAGS["running"]
        and seq in session.pose_time_us and session.pose_time_us[seq] >= session.run_start_us
    ]
    assert len(steps) > 1000
    assert all(k == step for k, step in steps), [p for p in steps if p[0] != p[1]][:5]
    clean = n.simulate(sc)["metrics"]
    assert not result.metrics["diverged"]
    for axis in ("x", "y"):
        assert result.metrics["rmse"][axis] < 1.5 * clean["rmse"][axis] + 2e-3, (
            axis, session.events)


#: ``stream`` against an emulator of its own, over the ideal link (the link model is not what
#: these tests are about; ``tests/test_link_model.py`` tests the bluetooth one).
IDEAL_EMULATOR = ("--port", "emulator", "--link-model", "ideal")


def _cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    return subprocess.run(
        [sys.executable, "-m", "omniadrc", *args], capture_output=True, text=True,
        timeout=timeout, env=env, check=False,
    )


@needs_emulator
def test_stream_cli_json_log_plot_and_replay(tmp_path):
    log = tmp_path / "run.jsonl"
    png = tmp_path / "run.png"
    p = _cli("stream", *IDEAL_EMULATOR, "--source", "sim", "--duration", "3", "--tau", "0.1",
             "--log", str(log), "--plot", str(png), "--json", "--no-status")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    sim = json.loads(_cli("simulate", "--duration", "3", "--tau", "0.1", "--json").stdout)
    # the board closing the loop in lockstep computes what the host simulator computes
    assert out["horizon_s"] == sim["horizon_s"] == 3.0 and not out["diverged"]
    for key in ("rmse", "iae", "peak", "rmse_steady"):
        for axis in ("x", "y", "psi"):
            assert out[key][axis] == pytest.approx(sim[key][axis], rel=1e-3, abs=1e-7)
    link = out["link"]
    assert link["sent"] == 600  # 3 s at 200 Hz, every frame once
    assert link["corrupted"] == link["rejected"] == link["duplicates_refused"] == 0
    assert link["tx_dropped"] == link["acks_lost"] == link["missing_replies"] == 0
    # one round trip per answered pose, the pre-roll's and the shutdown's included
    answered = sum(1 for line in log.read_text().splitlines()
                   if '"type":"telemetry"' in line.replace(" ", "")
                   and '"safety_report"' not in line)
    assert out["timing"]["rtt_ms"]["n"] >= link["sent"]
    assert out["timing"]["rtt_ms"]["n"] <= answered
    assert out["safety"] == {"blackouts": [], "board_disarmed_at_s": None}
    assert out["timing"]["inter_arrival_ms"]["p99"] is not None
    assert png.stat().st_size > 10_000
    p = _cli("plot", str(log), "--out", str(tmp_path / "again.png"))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "again.png").stat().st_size > 10_000
    p = _cli("stream", *IDEAL_EMULATOR, "--source", "replay", "--replay", str(log),
             "--replay-speed", "0", "--duration", "3", "--json", "--no-status")
    assert p.returncode == 0, p.stderr
    replayed = json.loads(p.stdout)
    assert replayed["link"]["sent"] == 600 and replayed["link"]["missing_replies"] == 0
    assert replayed["horizon_s"] == pytest.approx(3.0, abs=0.01)
    assert replayed["link"]["rejected"] == replayed["link"]["corrupted"] == 0
    # a lockstep replay runs on the log's time: however slow the host, the board never
    # disarmed
    assert replayed["safety"] == {"blackouts": [], "board_disarmed_at_s": None}


@needs_emulator
def test_mock_motion_capture_end_to_end(tmp_path):
    pytest.importorskip("motioncapture", reason="pip install 'omniadrc[mocap]'")
    log = tmp_path / "mocap.jsonl"
    p = _cli("stream", *IDEAL_EMULATOR, "--source", "mocap", "--system", "mock",
             "--subject", "robot", "--duration", "2", "--log", str(log), "--json", "--no-status",
             "--telemetry-divider", "1")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    # A live source runs in real time: 400 poses at 200 Hz, fewer on a loaded machine (the
    # host's loop, not the board, sets the pace), so the count only has to be plausible; each
    # pose sent must be answered, and none refused.
    # (On a loaded machine the board may also refuse poses that reached it too late, as on a
    # backed-up link: they are not answered, and that is the board's rule, not a fault here.)
    sent = out["link"]["sent"]
    assert sent > 50 and out["link"]["rejected"] == 0
    assert out["timing"]["rtt_ms"]["n"] > 50
    # the board ran on the mock subject's poses (a live run on a loaded machine may be cut
    # short by the board's own safety rules, as on a real link: not what is tested here)
    assert out["horizon_s"] > 0.2


def test_stream_refuses_a_plant_delay_below_the_boards_and_names_the_option():
    """Checked before any port is opened: no emulator needed."""
    p = _cli("stream", *IDEAL_EMULATOR, "--source", "sim", "--scenario",
             "paper-experiment-disturbed", "--duration", "1", "--no-status")
    assert p.returncode == 2 and p.stdout == ""
    (line,) = p.stderr.strip().splitlines()
    assert "plant.delay" in line and "--plant-delay board" in line and "0.095 s" in line


@needs_emulator
def test_lockstep_with_a_longer_plant_delay_matches_simulate(tmp_path):
    """The board imposes tau = 0.2 s, the scenario's plant has 0.25 s: the host adds 50 ms to
    the board's applied command, and the run matches ``simulate`` of the same scenario."""
    path = tmp_path / "mismatch.toml"
    text = Path(__file__).parents[1] / "scenarios/paper-experiment.toml"
    body = text.read_text().replace("[plant]\n", "[plant]\ndelay = { kind = \"constant\", "
                                    "value = 0.25 }\n", 1)
    path.write_text(body.replace("delay = 0.1 #", "delay = 0.2 #", 1))
    sc = validate_scenario(apply_overrides(load_scenario(str(path)), duration=8.0))
    assert sc["controller"]["delay"] == 0.2 and sc["plant"]["delay"]["value"] == 0.25
    p = _cli("stream", *IDEAL_EMULATOR, "--source", "sim", "--scenario", str(path),
             "--duration", "8", "--json", "--no-status")
    assert p.returncode == 0, p.stderr
    assert "adds tau_plant(t) - 0.2 s" in p.stderr
    ours = json.loads(p.stdout)
    ref = n.simulate(sc)["metrics"]
    held = n.simulate(validate_scenario({**sc, "plant": {**sc["plant"], "delay": None}}))
    assert held["metrics"]["rmse"]["x"] != pytest.approx(ref["rmse"]["x"], rel=1e-3)
    for key in ("rmse", "iae", "peak"):
        for axis in ("x", "y", "psi"):
            assert ours[key][axis] == pytest.approx(ref[key][axis], rel=1e-3, abs=1e-7), (key, axis)
