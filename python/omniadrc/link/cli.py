"""Subcommands of the host link: ``emulate``, ``stream`` and ``plot``.

Registered on the main parser by :func:`add_subcommands` (called from ``omniadrc.cli``).

* ``omniadrc emulate [--port N] [--image PATH] [--icount]``: the firmware's emulator image in
  QEMU, link UART on ``socket://127.0.0.1:N``, until Ctrl-C.
* ``omniadrc stream --port URL --source sim|vicon|mocap|replay [scenario options]
  [--faults SPEC] [--log FILE] [--plot FILE] [--json] [--view] [--rrd FILE]``: a session with
  the board (see :mod:`omniadrc.link.session`). ``--port emulator`` starts the emulator for the
  session; ``--view``/``--rrd`` show or save it in Rerun as it runs (:mod:`omniadrc.view`).
* ``omniadrc plot LOG [--out FILE.png]``: the trajectory and error figures of a session log.
* ``omniadrc status --port URL [--key FILE] [--json]``: how the board is (see
  :mod:`omniadrc.link.status`).
* ``omniadrc keygen --out FILE [--insecure]``: a new link key file (mode 0600, never
  overwritten; see :mod:`omniadrc.link.keys` and ``docs/security.md``).
* ``omniadrc firmware-path [--board discovery|emulator] [--bin] [--link-echo]``: the path of
  a firmware image (from the installed wheel, or a checkout's ``firmware/out/``); by default
  the Discovery ELF, the image to flash.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

SOURCES = ("sim", "vicon", "mocap", "replay")


def add_subcommands(subparsers: Any) -> None:
    """Adds ``emulate``, ``stream``, ``plot``, ``status`` and ``firmware-path`` to the
    ``omniadrc`` subparsers."""
    for name, help_text, add, run in (
        ("emulate", "run the firmware's emulator image in QEMU until Ctrl-C", _emulate_args,
         run_emulate),
        ("stream", "run a session with the board: poses out, commands and telemetry back",
         _stream_args, run_stream),
        ("plot", "draw the trajectory and error figures of a stream session log", _plot_args,
         run_plot),
        ("status", "ask the board how it is (armed, session, link counters, last safety "
         "event); changes nothing", _status_args, run_status),
        ("firmware-path", "print the path of a firmware image (default: the one to flash)",
         _firmware_path_args, run_firmware_path),
        ("keygen", "write a new link key file (32 random bytes, mode 0600, never overwritten)",
         _keygen_args, run_keygen),
    ):
        p = subparsers.add_parser(name, help=help_text, description=help_text)
        add(p)
        p.set_defaults(_run=run, _prog=p.prog)


# -- status --------------------------------------------------------------------------------------


def _status_args(p: argparse.ArgumentParser) -> None:
    from omniadrc.link.status import add_arguments

    add_arguments(p)


def run_status(args: argparse.Namespace) -> int:
    """``omniadrc status``."""
    from omniadrc.link.status import run

    return run(args)


# -- keygen --------------------------------------------------------------------------------------


def _keygen_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="FILE", help="the key file to write")
    p.add_argument(
        "--insecure", action="store_true",
        help="write the insecure marker instead of a key: a board given it arms without a "
        "key (anyone on the link can then arm it; for a bench without radio only)",
    )


def run_keygen(args: argparse.Namespace) -> int:
    """``omniadrc keygen``."""
    from omniadrc.link.keys import KEY_SECTOR_HINT, generate

    path = generate(args.out, insecure=args.insecure)
    what = "insecure marker" if args.insecure else "link key"
    print(f"{what} written to {path} (mode 0600); {KEY_SECTOR_HINT.format(path=path)}")
    return 0


def load_key_arg(args: argparse.Namespace) -> bytes | None:
    """The host's key of ``--key FILE`` (None without it)."""
    from omniadrc.link.keys import load

    return load(args.key) if getattr(args, "key", None) else None


# -- emulate -------------------------------------------------------------------------------------


def _emulate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=int, default=0, help="TCP port of the link UART (0: a free one)")
    p.add_argument("--image", default=None, help="emulator ELF (default: the build output)")
    p.add_argument(
        "--icount", action="store_true",
        help="count instructions (-icount shift=0): virtual time = instructions",
    )
    p.add_argument("--baud", type=int, default=115200,
                   help="baud rate of the emulated link (default 115200, 8N1)")
    k = p.add_mutually_exclusive_group()
    k.add_argument("--key", default=None, metavar="FILE",
                   help="link key file loaded into the board's key sector (omniadrc keygen); "
                   "without it the board has no key and refuses to arm")
    k.add_argument("--insecure", action="store_true",
                   help="start the board insecure on purpose: it arms without a key")
    add_link_model_arguments(p, default="bluetooth")


def add_link_model_arguments(p: argparse.ArgumentParser, default: str | None) -> None:
    """``--link-model`` and ``--link-seed`` (``--baud`` is the command's own option)."""
    from omniadrc.link.linkmodel import LINK_MODELS

    p.add_argument(
        "--link-model", choices=LINK_MODELS, default=default,
        help="how slow the emulated link is: ideal (QEMU's port, no baud rate), uart (paced "
        "at --baud), bluetooth (uart plus an ESP32 SPP bridge's latency and stalls; see "
        "docs/link.md)" + (f"; default {default}" if default else
                           "; default bluetooth, with --port emulator only"),
    )
    p.add_argument("--link-seed", type=int, default=0, metavar="N",
                   help="seed of the bluetooth model's jitter and stalls (default 0)")


def link_model_from_args(args: argparse.Namespace, default: str = "bluetooth") -> Any:
    """The :class:`~omniadrc.link.linkmodel.LinkModel` of ``--link-model``, ``--baud`` and
    ``--link-seed``."""
    from omniadrc.link.linkmodel import LinkModel

    return LinkModel(args.link_model or default, baud=args.baud, seed=args.link_seed)


def run_emulate(args: argparse.Namespace) -> int:
    """``omniadrc emulate``."""
    from omniadrc.link.emulator import ICOUNT_INSTRUCTIONS, Emulator, run_until_interrupted
    from omniadrc.link.keys import INSECURE_MARKER, load_board_key

    key = INSECURE_MARKER if args.insecure else load_board_key(args.key) if args.key else None
    emu = Emulator(
        port=args.port, image=args.image, icount=ICOUNT_INSTRUCTIONS if args.icount else None,
        link_model=link_model_from_args(args), key=key,
    )
    return run_until_interrupted(emu)


# -- stream --------------------------------------------------------------------------------------


def _stream_args(p: argparse.ArgumentParser) -> None:
    from omniadrc.commands.simulate import (
        CONTROLLERS,
        DISTURBANCES,
        add_scenario_arguments,
        gain_argument,
    )

    p.add_argument(
        "--port", required=True, metavar="URL",
        help="serial device or pyserial URL (/dev/ttyUSB0, /dev/rfcomm0, COM3, "
        "socket://127.0.0.1:N), or 'emulator' to start the emulator for this session",
    )
    p.add_argument("--baud", type=int, default=115200, help="baud rate (default 115200)")
    p.add_argument("--key", default=None, metavar="FILE",
                   help="the board's link key file (omniadrc keygen; --port emulator makes "
                   "its own)")
    add_link_model_arguments(p, default=None)
    p.add_argument("--source", choices=SOURCES, default="sim", help="where poses come from")
    add_scenario_arguments(p, default="paper-experiment")
    p.add_argument("--controller", choices=CONTROLLERS, default=None, help="controller.kind")
    p.add_argument("--tau", type=float, default=None, metavar="S", help="imposed delay, s")
    p.add_argument("--order", "-p", type=int, default=None, metavar="P", help="observer order p")
    p.add_argument("--k", type=gain_argument, default=None, metavar="K", help="tracking gain K")
    p.add_argument("--disturbance", choices=DISTURBANCES, default=None, help="sim disturbance")
    p.add_argument(
        "--plant-delay", choices=("scenario", "board"), default="scenario",
        help="--source sim: 'scenario' (default) keeps the scenario's plant delay model by "
        "adding tau_plant - tau_board to the board's delay (refused if that could be "
        "negative); 'board' drops plant.delay, the board's delay is the plant's",
    )
    p.add_argument(
        "--faults", default="", metavar="SPEC",
        help="faults to inject, comma-separated NAME=VALUE (docs/link.md): flip, drop, dup, "
        "reorder, garbage, truncate, nan, inf, range, blackout, occlude; on what the board "
        "sends: rx-drop, rx-blackout, rx-delay; seed",
    )
    p.add_argument("--log", default=None, metavar="FILE", help="session log (JSON Lines)")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="figure of the run")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--no-status", action="store_true", help="no live status line")
    from omniadrc import view

    view.add_arguments(p)
    g = p.add_argument_group("motion capture")
    g.add_argument("--host", default=None, help="motion-capture server address")
    g.add_argument("--subject", default="robot", help="rigid body / subject name")
    g.add_argument(
        "--system", default="mock", choices=("vicon", "optitrack", "qualisys", "vrpn", "mock"),
        help="--source mocap: the motioncapture backend",
    )
    g.add_argument("--mock-bodies", default=None, help="mock backend: 'name(x,y,z,qw,qx,qy,qz)'")
    g.add_argument(
        "--replay", default=None, metavar="LOG",
        help="--source replay: the recorded log (or --log FILE); --log then names the new "
        "session's log",
    )
    g.add_argument(
        "--replay-speed", type=float, default=1.0,
        help="replay pace (1: original timing; 0: lockstep, as fast as the board answers)",
    )
    b = p.add_argument_group("board")
    b.add_argument(
        "--telemetry-divider", type=int, default=None, metavar="N",
        help="telemetry every n-th step (default: the smallest that fits --baud, 1 in "
        "lockstep; see docs/link.md)",
    )
    b.add_argument("--speed-kp", type=float, default=0.0, help="wheel speed loop kp")
    b.add_argument("--speed-ki", type=float, default=0.0, help="wheel speed loop ki")
    b.add_argument("--speed-ff", type=float, default=0.1, help="wheel speed feed-forward")
    b.add_argument("--healthy", type=float, default=1.0, metavar="S", help="healthy link time")
    b.add_argument(
        "--reply-timeout", type=float, default=0.25, metavar="S",
        help="pre-roll: how long a pose's telemetry may take (default 0.25 s; in lockstep "
        "the host waits up to 10 s)",
    )


def _replay_log_arguments(args: argparse.Namespace) -> None:
    """``--source replay --log FILE`` replays FILE (the issue's spelling); ``--replay FILE``
    does too and then ``--log`` names the new session's log. A recorded log is never
    overwritten: writing the session log over the log being replayed is refused."""
    if args.source != "replay":
        return
    if not args.replay and args.log:
        args.replay, args.log = args.log, None
        return
    if args.replay and args.log and Path(args.log).resolve() == Path(args.replay).resolve():
        raise ValueError(
            f"--log {args.log} is the log being replayed; give the session log another name"
        )


def _source(args: argparse.Namespace, scenario: dict[str, Any]) -> Any:
    from omniadrc.link import sources

    if args.source == "sim":
        return sources.SimSource(scenario)
    initial = scenario["plant"].get("initial_pose") or (0.0, 0.0, 0.0)
    if args.source == "mocap":
        return sources.MocapSource(
            args.system, args.subject, host=args.host, mock_bodies=args.mock_bodies,
            mock_pose=tuple(initial), mock_rate=1.0 / scenario["run"]["sample_time"],
        )
    if args.source == "vicon":
        if not args.host:
            raise ValueError("--source vicon needs --host")
        return sources.ViconSource(args.host, args.subject)
    if not args.replay:
        raise ValueError("--source replay needs the recorded log: --log FILE (or --replay FILE)")
    return sources.ReplaySource(args.replay, speed=args.replay_speed)


def _sim_plant_delay(scenario: dict[str, Any], choice: str) -> dict[str, Any]:
    """``--plant-delay``: the scenario as the simulated robot plays it (``board``: without
    its plant delay model, with a note on stderr)."""
    from omniadrc.link.sources import extra_plant_delay
    from omniadrc.scenario import validate_scenario

    if choice != "board" or extra_plant_delay(scenario) is None:
        return scenario
    print(
        f"omniadrc stream: note: plant.delay ({scenario['plant']['delay']['kind']}) "
        "replaced by the board's delay (--plant-delay board)", file=sys.stderr,
    )
    return validate_scenario({**scenario, "plant": {**scenario["plant"], "delay": None}})


def run_stream(args: argparse.Namespace) -> int:
    """``omniadrc stream``."""
    from omniadrc.commands.simulate import json_metrics, scenario_from_args
    from omniadrc.link.emulator import Emulator, Terminated
    from omniadrc.link.faults import check_receive_side, describe, parse_faults
    from omniadrc.link.logfile import LogWriter
    from omniadrc.link.serial_link import SerialLink
    from omniadrc.link.session import Session, StreamOptions
    from omniadrc.view import check as check_view
    from omniadrc.view import open_live

    if args.link_model is not None and args.port != "emulator":
        raise ValueError(
            f"--link-model applies to --port emulator only ({args.port} has the link it has)"
        )
    if args.telemetry_divider is not None and not 1 <= args.telemetry_divider <= 255:
        raise ValueError(f"--telemetry-divider must be in 1..=255, got {args.telemetry_divider}")
    lockstep = args.source == "sim" or (args.source == "replay" and args.replay_speed == 0)
    if lockstep and (args.telemetry_divider or 1) != 1:
        raise ValueError(
            f"--telemetry-divider {args.telemetry_divider}: a lockstep session needs the "
            "board's answer to every pose (the divider is 1 there)"
        )
    check_view(args)  # a missing extra fails before the session, not after it
    if args.key and args.port == "emulator":
        raise ValueError("--key: --port emulator makes its own key (give the key to "
                         "`omniadrc emulate --key FILE` and stream to its URL instead)")
    key = load_key_arg(args)
    faults = parse_faults(args.faults)
    check_receive_side(faults, lockstep)
    scenario = scenario_from_args(args)
    if args.source == "sim":
        scenario = _sim_plant_delay(scenario, args.plant_delay)
    options = StreamOptions(
        duration=float(scenario["run"]["duration"]),
        healthy_s=args.healthy,
        reply_timeout=args.reply_timeout,
        telemetry_divider=args.telemetry_divider,
        speed_kp=args.speed_kp, speed_ki=args.speed_ki, speed_ff=args.speed_ff,
        status=not args.no_status and sys.stderr.isatty(),
    )
    _replay_log_arguments(args)
    source = _source(args, scenario)
    if getattr(source, "extra_delay", None):
        print(f"omniadrc stream: note: {source.extra_delay}", file=sys.stderr)
    emulator = None
    url = args.port
    if url == "emulator":
        emulator = Emulator(link_model=link_model_from_args(args)).start()
        url = emulator.url
        key = emulator.key
    log = LogWriter(args.log) if args.log else None
    live = None
    try:
        live = open_live(
            args, scenario, truth=args.source == "sim",
            name=f"stream {args.source} via {args.port}",
        )
        link = SerialLink(url, baudrate=args.baud, key=key).open()
        try:
            session = Session(link, source, scenario, options, faults, log, view=live)
            result = session.run()
        finally:
            link.close()
    finally:
        source.close()
        if log is not None:
            log.close()
        if live is not None:
            live.close()
        if emulator is not None:
            emulator.close()
    if args.plot:
        from omniadrc import plots

        run = result.run if len(result.run.get("t", [])) else None
        if run is None and args.log:
            from omniadrc.link.logfile import log_to_run, read_log

            run = log_to_run(read_log(args.log))
        if run is not None and len(run["t"]):
            plots.plot_run(
                run, args.plot, title=f"stream {args.source} via {args.port}",
                estimate="F̂(t+τ)",
            )
    if args.json:
        print(json.dumps(json_metrics(result.as_json()), allow_nan=False))
    else:
        print(format_result(result))
        if faults.active:
            from omniadrc.link.faults import FaultCounters

            counters = FaultCounters(**result.link["faults"])
            print(describe(counters, faults))
        for label, path in (("log", args.log), ("plot", args.plot), ("rrd", args.rrd)):
            if path:
                print(f"{label}: {path}")
    if isinstance(session.interruption, Terminated):
        return 128 + session.interruption.signum
    return 130 if result.interrupted else 0


def format_result(result: Any) -> str:
    """A readable summary of a session."""
    m = result.metrics
    lines = [f"{'metric':<16}{'x [m]':>12}{'y [m]':>12}{'psi [rad]':>12}"]
    for key in ("rmse", "iae", "peak", "rmse_steady"):
        v = m.get(key) or {}
        lines.append(
            f"{key:<16}{v.get('x', float('nan')):>12.5g}{v.get('y', float('nan')):>12.5g}"
            f"{v.get('psi', float('nan')):>12.5g}"
        )
    lines.append(f"horizon {m.get('horizon_s', 0):g} s, diverged: {m.get('diverged')}")
    link = result.link
    lines.append(
        f"link: sent {link['sent']}, corrupted {link['corrupted']}, rejected {link['rejected']}"
        f" (expected {link['expected_rejected']}), duplicates refused "
        f"{link['duplicates_refused']}, missing replies {link['missing_replies']}, "
        f"acks lost {link['acks_lost']}, board tx dropped {link['tx_dropped']}"
    )
    t = result.timing

    def ms(v: Any) -> str:
        return "–" if v is None else f"{float(v):.3g}"

    lines.append(
        f"timing: inter-arrival p50 {ms(t['inter_arrival_ms']['p50'])} ms, p99 "
        f"{ms(t['inter_arrival_ms']['p99'])} ms, max {ms(t['inter_arrival_ms']['max'])} ms; "
        f"rtt p50 {ms(t['rtt_ms']['p50'])} ms"
    )
    for b in result.safety["blackouts"]:
        head = f"blackout {b['duration_s']:g} s at {b['start_s']:g} s: "
        if not b.get("armed_at_start", True):
            lines.append(head + "the board was already disarmed (nothing to measure)")
            continue
        lines.append(
            head + f"zero command after {ms(b['zero_command_ms'])} ms, disarmed after "
            f"{ms(b['disarm_ms'])} ms ({b.get('measured_by') or 'not seen'}, {b['clock']})"
        )
    return "\n".join(lines)


# -- plot ----------------------------------------------------------------------------------------


def _plot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="a session log written by stream --log")
    p.add_argument("--out", default=None, metavar="FILE.png", help="figure (default: LOG.png)")


def run_plot(args: argparse.Namespace) -> int:
    """``omniadrc plot``."""
    from omniadrc import plots
    from omniadrc.link.logfile import log_to_run, read_log

    log = read_log(args.log)
    run = log_to_run(log)
    if not len(run["t"]):
        raise ValueError(f"{args.log}: no running steps to plot")
    out = Path(args.out) if args.out else Path(args.log).with_suffix(".png")
    title = f"{log.header.get('source', '?')} via {log.header.get('port', '?')}"
    plots.plot_run(run, out, title=title, estimate="F̂(t+τ)")
    print(f"plot: {out}")
    return 0


# -- firmware-path -------------------------------------------------------------------------------


def _firmware_path_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--board", choices=("discovery", "emulator"), default="discovery",
        help="which build (default: discovery, the real board)",
    )
    p.add_argument("--bin", action="store_true", help="the raw BIN (flash at 0x08000000)")
    p.add_argument(
        "--link-echo", action="store_true",
        help="the link_echo image (checks the ESP32 bridge and baud rate; discovery only)",
    )


def run_firmware_path(args: argparse.Namespace) -> int:
    """``omniadrc firmware-path``: prints one path, e.g. for
    ``probe-rs download --chip STM32F407VGTx "$(omniadrc firmware-path)"``."""
    from omniadrc.link.emulator import firmware_image

    if args.link_echo and args.board != "discovery":
        raise ValueError("--link-echo: only the discovery build has a link_echo image")
    name = "link_echo" if args.link_echo else "omniadrc"
    fmt = "bin" if args.bin else "elf"
    if args.board == "emulator" and fmt == "bin":
        raise ValueError("--bin: the emulator runs the ELF; only the discovery build has a BIN")
    print(firmware_image(args.board, fmt, name))
    return 0
