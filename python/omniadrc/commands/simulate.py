"""Simulate one closed loop on a scenario and report its tracking metrics.

The scenario is a shipped name (``paper-simulation``, ``paper-experiment``,
``paper-experiment-disturbed``, ``lab-disturbed``) or a TOML file; the options override its
values. With ``--json`` one JSON object is printed with the keys ``rmse``, ``iae``, ``peak``,
``rmse_steady`` (each ``{"x", "y", "psi"}``, metres and radians), ``diverged``,
``divergence_time``, ``horizon_s``, ``delay_estimate`` (with ``--estimate-delay`` or
``[controller.delay_estimation]``: ``{"final_s", "converged_at_s", "max_error_s"}``, the last
estimate, the first time after which it stays within two samples of the plant's delay or
``null``, the largest error over the steady window; else ``null``), ``floor``
(``{"x", "y"}``: ``σ √(τ³/3)``, the error that no controller can avoid under the scenario's
random-walk disturbance of intensity σ over the delay τ; 0 without one),
``floor_with_noise`` (``{"x", "y"}``: the same bound once the measurement noise is counted,
the error of the best possible prediction from the noisy poses, a steady-state Kalman filter;
see ``docs/method.md``), ``effort``
(``{"x", "y", "psi"}``: the RMS of the command's rate of change, body frame, m/s² and
rad/s²), ``predictor`` (the prediction settings in use) and more; without it a readable table.
``--view`` shows the run in the Rerun viewer, ``--rrd FILE`` saves that recording
(:mod:`omniadrc.view`, the ``viz`` extra).

The JSON is strict (no ``NaN`` or ``Infinity`` tokens): a number that is not finite is written
as ``null``. So is every steady metric (``rmse_steady``, ``iae_steady``, ``peak_steady``) of a
run that diverged before its steady window (the second half of the planned run) began: there
is no steady sample to measure. ``divergence_time`` is ``null`` for a run that did not diverge.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from omniadrc import _native, view
from omniadrc.scenario import apply_overrides, load_scenario, scenario_names, validate_scenario

NAME = "simulate"
HELP = "simulate one closed loop on a scenario and print its metrics"

#: The controller names: the core's one table (``ControllerKind``), from the native module.
CONTROLLERS: tuple[str, ...] = tuple(_native.CONTROLLER_KINDS)
DISTURBANCES = ("none", "constant", "sinusoid", "step", "slope", "random-walk")


def gain_argument(text: str) -> float | list[float]:
    """``K``: one number (all axes) or three comma-separated numbers ``kx,ky,kpsi`` (1/s)."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number or kx,ky,kpsi, got {text!r}"
        ) from None
    if len(values) == 1:
        return values[0]
    if len(values) == 3:
        return values
    raise argparse.ArgumentTypeError(f"expected 1 or 3 numbers, got {len(values)}")


def add_scenario_arguments(parser: argparse.ArgumentParser, default: str) -> None:
    """The scenario selection and override options shared with ``sweep``."""
    parser.add_argument(
        "--scenario", default=default, metavar="NAME|FILE",
        help=f"shipped scenario ({', '.join(scenario_names())}) or a TOML file "
        f"(default: {default})",
    )
    parser.add_argument(
        "--discretization", choices=("exact", "euler"), default=None,
        help="observer discretisation (observer.discretization)",
    )
    parser.add_argument(
        "--noise", type=float, default=None, metavar="M",
        help="position noise standard deviation, m (measurement.position_noise)",
    )
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S", help="simulated time, s (run.duration)"
    )
    parser.add_argument(
        "--seed", type=int, default=None, metavar="N", help="seed of every random source (run.seed)"
    )
    parser.add_argument(
        "--predictor", choices=("auto", "taylor", "fixed"), default=None,
        help="disturbance prediction (predictor.mode): auto = the core's noise- and "
        "mismatch-aware rule, taylor = the paper's full series",
    )
    parser.add_argument(
        "--predictor-terms", type=int, default=None, metavar="Q",
        help="Taylor terms q (predictor.terms; sets --predictor fixed)",
    )
    parser.add_argument(
        "--predictor-filter", type=float, default=None, metavar="RAD_S",
        help="low-pass on the derivative terms, rad/s, 0 = none (predictor.filter; fixed)",
    )
    parser.add_argument(
        "--predictor-outer-filter", type=float, default=None, metavar="RAD_S",
        help="low-pass on the whole prediction, its lag predicted away, rad/s, 0 = none "
        "(predictor.outer_filter; fixed)",
    )
    parser.add_argument(
        "--predictor-oscillator", type=float, default=None, metavar="RAD_S",
        help="model the disturbance as a constant plus an oscillator at this frequency, "
        "predicted exactly over tau, rad/s, 0 = none (predictor.oscillator; any mode)",
    )
    parser.add_argument(
        "--error-prediction", choices=("exponential", "in-flight"), default=None,
        help="tracking error tau ahead (controller.error_prediction): the paper's e^(-K tau), "
        "or over the commands in flight",
    )
    parser.add_argument(
        "--command-filter", type=float, default=None, metavar="RAD_S",
        help="first-order low-pass on the feedback part of the proposed command, K e(t+tau) + "
        "F(t+tau): smoother commands from noisy poses, rad/s, 0 = none "
        "(controller.command_filter)",
    )
    parser.add_argument(
        "--estimate-delay", action="store_true", default=None,
        help="learn the delay online (controller.delay_estimation); --tau then sets the "
        "plant's true delay only",
    )
    parser.add_argument(
        "--tau-guess", type=float, default=None, metavar="S",
        help="the controller's initial delay guess, s (with --estimate-delay)",
    )
    parser.add_argument(
        "--start", choices=("curve", "blend"), default=None,
        help="reference start (start.reference): the curve as is, or a blend from the "
        "robot's first measured pose",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``omniadrc simulate``."""
    add_scenario_arguments(parser, default="paper-experiment")
    parser.add_argument(
        "--controller", choices=CONTROLLERS, default=None,
        help="controller (controller.kind): the proposed scheme or a baseline",
    )
    parser.add_argument(
        "--tau", type=float, default=None, metavar="S",
        help="input delay, s, for the controller and the plant (controller.delay)",
    )
    parser.add_argument(
        "--order", "-p", type=int, default=None, metavar="P",
        help="observer extended states p (observer.order)",
    )
    parser.add_argument(
        "--k", type=gain_argument, default=None, metavar="K",
        help="tracking gain, 1/s: K or kx,ky,kpsi (controller.tracking_gain)",
    )
    parser.add_argument(
        "--mismatch", type=float, default=None, metavar="M",
        help="plant delay tau (1 + M) while the controller assumes tau (e.g. 0.3 or -0.3)",
    )
    parser.add_argument(
        "--disturbance", choices=DISTURBANCES, default=None,
        help="replace the disturbance with a preset of size 0.05 m/s, rad/s",
    )
    parser.add_argument(
        "--plot", metavar="FILE.png", default=None, help="write a figure of the run"
    )
    parser.add_argument(
        "--log", metavar="FILE.csv", default=None, help="write the time series as CSV"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    view.add_arguments(parser)


#: The options of :func:`add_scenario_arguments` that set a scenario field as given
#: (``apply_overrides``' keywords of the same names). Its delay options (``--estimate-delay``,
#: ``--tau-guess``) depend on the delay of each run and are applied by each command.
SCENARIO_FIELD_OPTIONS = (
    "discretization", "noise", "duration", "seed", "predictor", "predictor_terms",
    "predictor_filter", "predictor_outer_filter", "predictor_oscillator", "start",
    "error_prediction", "command_filter",
)


def scenario_field_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The :data:`SCENARIO_FIELD_OPTIONS` given on the command line, as ``apply_overrides``
    keywords (None: not given, the file's value stays)."""
    return {key: getattr(args, key, None) for key in SCENARIO_FIELD_OPTIONS}


def scenario_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Loads ``args.scenario`` and applies every override given on the command line."""
    base = load_scenario(args.scenario)
    overrides = {
        **scenario_field_overrides(args),
        **{key: getattr(args, key, None) for key in (
            "controller", "tau", "order", "k", "disturbance", "mismatch", "estimate_delay",
            "tau_guess",
        )},
    }
    return validate_scenario(apply_overrides(base, **overrides))


STEADY_KEYS = ("rmse_steady", "iae_steady", "peak_steady")


def json_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The metrics as ``--json`` writes them: steady metrics ``None`` when the steady window
    holds no sample (diverged before it), every non-finite number ``None``."""
    out = dict(metrics)
    steady = metrics.get("rmse_steady")
    no_steady = isinstance(steady, Mapping) and all(
        isinstance(v, float) and math.isnan(v) for v in steady.values()
    )
    if no_steady:
        for key in STEADY_KEYS:
            if key in metrics:
                out[key] = {axis: None for axis in metrics[key]}
    return json_safe(out)


def json_safe(value: Any) -> Any:
    """NaN and ±inf become None (JSON has no such numbers); tuples become lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


SERIES = (
    "pose", "reference", "reference_velocity", "measured", "estimate", "error", "disturbance",
    "disturbance_estimate", "predicted_disturbance", "command_unsaturated", "command",
    "applied", "wheel_speeds",
)
_AXES = {
    "command": ("vx", "vy", "w"),
    "command_unsaturated": ("vx", "vy", "w"),
    "applied": ("vx", "vy", "w"),
    "wheel_speeds": ("w1", "w2", "w3"),
}


def write_log(run: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """The run's time series as CSV: ``t``, three columns per series (SI units), then
    ``delay_estimate`` (s, the delay the controller compensated) and ``delay_confidence``
    (0..1, 0 without estimation)."""
    header = ["t"]
    columns = [np.asarray(run["t"])[:, None]]
    for name in SERIES:
        axes = _AXES.get(name, ("x", "y", "psi"))
        header += [f"{name}_{a}" for a in axes]
        columns.append(np.asarray(run[name]))
    for name in ("delay_estimate", "delay_confidence"):
        header.append(name)
        columns.append(np.asarray(run[name])[:, None])
    data = np.hstack(columns)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(data.tolist())


def format_table(scenario: Mapping[str, Any], metrics: Mapping[str, Any]) -> str:
    """The metrics as a readable text table."""
    c = scenario["controller"]
    o = scenario["observer"]
    lines = [
        f"scenario {scenario.get('name') or '(unnamed)'}: controller {c['kind']}, "
        f"tau = {c['delay']:g} s, p = {o['order']}, K = {c['tracking_gain']}, "
        f"observer {o['discretization']}",
        f"horizon {metrics['horizon_s']:g} s ({metrics['steps']} steps), steady window from "
        f"{metrics['steady_start_s']:g} s",
        "",
        f"{'metric':<24}{'x [m]':>14}{'y [m]':>14}{'psi [rad]':>14}",
    ]
    labels = (
        ("rmse", "RMSE"), ("iae", "IAE [·s]"), ("peak", "peak |e|"),
        ("rmse_steady", "RMSE (steady)"), ("peak_steady", "peak |e| (steady)"),
        ("floor", "floor σ√(τ³/3)"), ("floor_with_noise", "floor with noise"),
        ("effort", "effort [/s]"),
    )
    no_steady = all(math.isnan(v) for v in metrics["rmse_steady"].values())
    for key, label in labels:
        m = metrics[key]
        if no_steady and key in STEADY_KEYS:
            lines.append(f"{label:<24}{'–':>14}{'–':>14}{'–':>14}  (diverged before the window)")
            continue
        lines.append(f"{label:<24}{m['x']:>14.6g}{m['y']:>14.6g}{m['psi']:>14.6g}")
    estimate = metrics.get("delay_estimate")
    if estimate:
        conv = estimate["converged_at_s"]
        lines.append(
            f"delay estimate: final {estimate['final_s']:.4f} s, within two samples of the "
            f"plant's from {'never' if conv is None else f'{conv:g} s'}, steady max error "
            f"{estimate['max_error_s']:.4g} s"
        )
    if metrics["diverged"]:
        lines.append(f"DIVERGED at t = {metrics['divergence_time']:g} s")
    else:
        lines.append("diverged: no")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the scenario and print/write what was asked."""
    scenario = scenario_from_args(args)
    view.check(args)  # a missing extra fails before the run, not after it
    result = _native.simulate(scenario)
    metrics = result["metrics"]
    if args.log:
        write_log(result, args.log)
    if view.wanted(args):
        c = scenario["controller"]
        view.record_simulation(
            result, scenario, view=args.view, rrd=args.rrd,
            name=f"simulate {scenario.get('name') or args.scenario}: {c['kind']}, "
            f"τ = {c['delay']:g} s",
        )
    if args.plot:
        from omniadrc import plots

        c = scenario["controller"]
        plots.plot_run(
            result, args.plot,
            title=f"{scenario.get('name') or args.scenario}: {c['kind']}, τ = {c['delay']:g} s, "
            f"p = {scenario['observer']['order']}",
        )
    if args.json:
        out = json_metrics(metrics)
        out["scenario"] = scenario.get("name") or str(args.scenario)
        out["controller"] = scenario["controller"]["kind"]
        out["tau"] = scenario["controller"]["delay"]
        out["floor"] = {"x": metrics["floor"]["x"], "y": metrics["floor"]["y"]}
        noisy = metrics["floor_with_noise"]
        out["floor_with_noise"] = {"x": noisy["x"], "y": noisy["y"]}
        out["predictor"] = _native.predictor_settings(scenario)
        out["delay_estimate"] = metrics.get("delay_estimate")
        print(json.dumps(json_safe(out), allow_nan=False))
    else:
        print(format_table(scenario, metrics))
        for label, path in (("log", args.log), ("plot", args.plot),
                            ("rrd", getattr(args, "rrd", None))):
            if path:
                print(f"{label}: {path}")
    return 0
