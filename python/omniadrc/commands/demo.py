"""The main job of ``make demo``: the firmware in the emulator with the robot simulated, then the
paper's reproduction and the headline delay table.

1. **Firmware in the emulator.** Boots the firmware's emulator image in QEMU (the
   ``netduinoplus2`` STM32F4 machine) and runs ``omniadrc stream --source sim`` on
   ``paper-experiment`` at τ = 0.2 s for 60 s of robot time, in lockstep: the host simulates the
   robot, the emulated board runs the controller from the pose it gets over the serial link and
   sends its command back. Prints the metrics, writes the plot and the session log.
2. **The same scenario in the simulator** (``omniadrc simulate``): the metrics of both side by
   side with their difference (the board runs the same core code in f32 from its configuration
   as received in f32, so they agree closely but not to the last bit).
3. ``omniadrc reproduce`` into ``OUT/reproduce``: Figures 3-4, experiment figures, Tables 1-3
   next to the paper's numbers, and ``report.md``.
4. The largest delay each controller tracks on ``paper-experiment-disturbed`` into
   ``OUT/delays`` (``omniadrc sweep``).

Without QEMU or the emulator image, part 1 is skipped with a note on how to get them, parts 2-4
still run, and the exit status is 1. ``--quick`` shortens every run (for tests).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path
from typing import Any

from omniadrc import _native
from omniadrc.commands import reproduce, sweep
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

NAME = "demo"
HELP = (
    "the firmware in the emulator on the simulated robot, compared with simulate; the paper "
    "reproduced; the largest tracked delay per controller"
)

#: The stream part: scenario, delay (s) and robot time (s; ``--quick``: the second value).
STREAM_SCENARIO = "paper-experiment"
STREAM_TAU = 0.2
STREAM_DURATION = (60.0, 4.0)
#: Keys of the side-by-side comparison.
COMPARED = (("rmse", "RMSE"), ("iae", "IAE"), ("peak", "peak |e|"), ("rmse_steady", "RMSE steady"))
AXES = (("x", "m"), ("y", "m"), ("psi", "rad"))
#: The demo's link: ideal, because the lockstep's pace is one round trip per step, and over
#: the bluetooth model (≈ 60 ms a round trip at 115200 baud) 60 s of robot time would take
#: about 12 minutes of wall time; ``--link-model bluetooth`` runs it so (``docs/link.md``).
DEMO_LINK_MODEL = "ideal"
QEMU_HINT = "install QEMU: apt-get install qemu-system-arm (Debian/Ubuntu)"
IMAGE_HINT = (
    "build the emulator image: make firmware (or bash scripts/firmware.sh build --board "
    "emulator)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``omniadrc demo``."""
    parser.add_argument(
        "--out", default="out/demo", metavar="DIR", help="output directory (default out/demo)"
    )
    parser.add_argument("--quick", action="store_true", help="shortened runs (for tests and CI)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    from omniadrc.link.cli import add_link_model_arguments

    parser.add_argument("--baud", type=int, default=115200,
                        help="baud rate of the emulated link (--link-model uart|bluetooth)")
    add_link_model_arguments(parser, default=DEMO_LINK_MODEL)


def _say(text: str = "") -> None:
    print(text, flush=True)


def _part(number: int, title: str) -> None:
    _say()
    _say(f"== [{number}/4] {title}")


def emulator_problem() -> str | None:
    """Why the emulator cannot run here (with how to fix it), or None."""
    from omniadrc.link.emulator import EmulatorError, default_image, find_qemu

    problems = []
    try:
        find_qemu()
    except EmulatorError:
        problems.append(f"qemu-system-arm is not installed: {QEMU_HINT}")
    try:
        default_image()
    except EmulatorError as exc:
        problems.append(f"{exc}".split(";")[0] + f": {IMAGE_HINT}")
    return "; ".join(problems) or None


def stream_scenario(quick: bool) -> dict[str, Any]:
    """The scenario of parts 1 and 2."""
    duration = STREAM_DURATION[1] if quick else STREAM_DURATION[0]
    return validate_scenario(
        apply_overrides(load_scenario(STREAM_SCENARIO), tau=STREAM_TAU, duration=duration)
    )


def run_stream(
    scenario: dict[str, Any], out: Path, progress: bool, link_model: Any = None
) -> tuple[Any, list[Path]]:
    """Part 1: the session against the emulated firmware; its result and the files written."""
    from omniadrc.link import keys
    from omniadrc.link.cli import format_result
    from omniadrc.link.emulator import Emulator
    from omniadrc.link.logfile import LogWriter
    from omniadrc.link.serial_link import SerialLink
    from omniadrc.link.session import Session, StreamOptions
    from omniadrc.link.sources import SimSource

    log_path = out / "stream.jsonl"
    console = out / "emulator_console.log"
    # The demo's own link key, made on the first run (as `omniadrc keygen --out` would): the
    # emulated board gets it in its key sector, the host signs with it.
    key_path = out / "demo.key"
    made_key = not key_path.exists()
    if made_key:
        keys.generate(key_path)
    key = keys.load(key_path)
    source = SimSource(scenario)
    started = time.perf_counter()
    with Emulator(console_log=console, link_model=link_model, key=key) as emu:
        _say(f"QEMU netduinoplus2 booted {emu.image} (link UART on {emu.url})")
        _say(f"link: {emu.describe_link()}")
        new = " (new)" if made_key else ""
        _say(f"link key: {key_path}{new}, signed frames (docs/security.md)")
        _say(
            f"streaming {scenario['run']['duration']:g} s of robot time in lockstep: pose k → "
            "board → command for pose k → the simulated robot advances one T_s …"
        )
        link = SerialLink(emu.url, key=emu.key).open()
        log = LogWriter(log_path)
        try:
            options = StreamOptions(
                duration=float(scenario["run"]["duration"]), status=progress,
            )
            result = Session(link, source, scenario, options, None, log).run()
        finally:
            link.close()
            log.close()
            source.close()
    _say(f"session finished in {time.perf_counter() - started:.1f} s of wall time")
    if result.interrupted:
        raise KeyboardInterrupt
    _say()
    _say(format_result(result))
    written = [log_path, console, key_path]
    if len(result.run.get("t", [])):
        from omniadrc import plots

        plot = out / f"stream_{STREAM_SCENARIO}_tau{STREAM_TAU:g}.png"
        plots.plot_run(
            result.run, plot,
            title=f"Firmware in the emulator, robot simulated: {STREAM_SCENARIO}, "
            f"τ = {STREAM_TAU:g} s, p = {scenario['observer']['order']}",
            estimate="F̂(t+τ)",
        )
        written.insert(0, plot)
    return result, written


def comparison_rows(
    firmware: dict[str, Any] | None, simulated: dict[str, Any]
) -> list[list[Any]]:
    """Rows ``[metric, axis, unit, firmware, simulate, difference, relative difference]``."""
    rows = []
    for key, label in COMPARED:
        for axis, unit in AXES:
            unit_text = f"{unit}·s" if key == "iae" else unit
            s = float(simulated[key][axis])
            if firmware is None:
                rows.append([label, axis, unit_text, None, s, None, None])
                continue
            f = float(firmware[key][axis])
            diff = f - s
            rel = abs(diff) / abs(s) if s != 0 and math.isfinite(s) else None
            rows.append([label, axis, unit_text, f, s, diff, rel])
    return rows


def _num(v: Any, width: int, fmt: str = ".6g") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return f"{'–':>{width}}"
    return f"{v:>{width}{fmt}}"


def format_comparison(rows: list[list[Any]]) -> str:
    """The side-by-side comparison as a text table."""
    lines = [
        f"{'metric':<13}{'axis':<5}{'unit':<7}{'firmware (QEMU)':>17}{'simulate':>14}"
        f"{'difference':>13}{'relative':>11}"
    ]
    for label, axis, unit, f, s, diff, rel in rows:
        lines.append(
            f"{label:<13}{axis:<5}{unit:<7}{_num(f, 17)}{_num(s, 14)}{_num(diff, 13, '.2e')}"
            f"{_num(rel, 11, '.1e')}"
        )
    return "\n".join(lines)


def write_comparison(rows: list[list[Any]], out: Path, header: str) -> list[Path]:
    """The comparison as CSV and Markdown."""
    names = ["metric", "axis", "unit", "firmware_qemu", "simulate", "difference", "relative"]
    csv_path = out / "stream_vs_simulate.csv"
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        w.writerows([["" if v is None else v for v in row] for row in rows])
    md_path = out / "stream_vs_simulate.md"
    md = reproduce._markdown_table(
        ["metric", "axis", "unit", "firmware in QEMU", "simulate", "difference", "relative"],
        rows,
    )
    md_path.write_text(f"# Firmware in the emulator against the simulator\n\n{header}\n\n{md}\n")
    return [csv_path, md_path]


def run(args: argparse.Namespace) -> int:
    """Run the four parts; exit status 1 if the emulator part could not run."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    # Progress bars only on a terminal (a log file would collect every redraw).
    progress = not args.no_progress and sys.stderr.isatty()
    problems: list[str] = []
    written: list[Path] = []
    scenario = stream_scenario(args.quick)
    tau, duration = scenario["controller"]["delay"], scenario["run"]["duration"]
    _say(
        f"omniadrc demo → {out}/ ({'quick' if args.quick else 'full'} run): the firmware in the "
        "emulator on the simulated robot, checked against the simulator; the paper's figures "
        "and tables; the largest tracked delay per controller."
    )

    # 1. The firmware in the emulator.
    _part(1, f"firmware in the emulator: stream --source sim, {STREAM_SCENARIO}, "
             f"τ = {tau:g} s, {duration:g} s")
    firmware = None
    stream_dir = out / "stream"
    stream_dir.mkdir(exist_ok=True)
    problem = emulator_problem()
    if problem is not None:
        problems.append(f"the emulator part was skipped: {problem}")
        _say(f"skipped: {problem}")
    else:
        try:
            from omniadrc.link.cli import link_model_from_args

            model = link_model_from_args(args, default=DEMO_LINK_MODEL)
            result, files = run_stream(scenario, stream_dir, progress, model)
            firmware = result.metrics
            written += files
        except OSError as exc:
            problems.append(f"the emulator part failed: {exc}")
            _say(f"failed: {exc}")

    # 2. The same scenario in the simulator.
    _part(2, "the same scenario in the simulator (simulate), side by side")
    simulated = _native.simulate(scenario)
    rows = comparison_rows(firmware, simulated["metrics"])
    _say(format_comparison(rows))
    header = (
        f"`{STREAM_SCENARIO}`, τ = {tau:g} s, p = {scenario['observer']['order']}, "
        f"{duration:g} s of robot time. Firmware: the emulator image in QEMU, the robot "
        "simulated on the host in lockstep (`omniadrc stream --source sim`); simulate: the "
        "same core code on the host (`omniadrc simulate`). Difference = firmware − simulate."
    )
    if firmware is not None:
        worst = max((r[6] for r in rows if r[6] is not None), default=float("nan"))
        _say(f"largest relative difference: {worst:.1e} (the board computes in f32 from its "
             "configuration as received in f32)")
        header += f" Largest relative difference: {worst:.1e}."
    else:
        header += " The firmware column is empty: the emulator part did not run."
    from omniadrc import plots

    sim_plot = stream_dir / f"simulate_{STREAM_SCENARIO}_tau{tau:g}.png"
    plots.plot_run(
        simulated, sim_plot,
        title=f"simulate: {STREAM_SCENARIO}, τ = {tau:g} s, p = {scenario['observer']['order']}",
    )
    written += [sim_plot, *write_comparison(rows, stream_dir, header)]

    # 3. The paper's reproduction.
    _part(3, "the paper reproduced in simulation (reproduce)")
    rep_dir = out / "reproduce"
    reproduce.run(argparse.Namespace(out=str(rep_dir), quick=args.quick, no_progress=not progress))
    written += [rep_dir / "report.md", rep_dir / "README.md"]

    # 4. The headline delay table.
    _part(4, "the largest delay each controller tracks (sweep on paper-experiment-disturbed)")
    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    delay_dir = out / "delays"
    sweep.run(parser.parse_args(
        ["--scenario", "paper-experiment-disturbed", "--tau", "0,0.1,0.2,0.3", "--order", "3,5",
         "--out", str(delay_dir), "--max-delay", "1.5", "--tolerance", "0.01"]
        + (["--duration", str(reproduce.QUICK_DURATION)] if args.quick else [])
    ))
    written += [delay_dir / "largest_tracked_delay.md", delay_dir / "largest_tracked_delay.csv",
                delay_dir / "sweep.csv", delay_dir / "sweep.png"]

    # Summary.
    _say()
    _say(f"== demo finished in {time.perf_counter() - started:.0f} s; files written:")
    for path in written:
        _say(f"  {path}")
    _say(f"  {rep_dir}/ (figures, tables: {len(list(rep_dir.iterdir()))} files)")
    if problems:
        for p in problems:
            print(f"omniadrc demo: {p}", file=sys.stderr)
        return 1
    return 0
