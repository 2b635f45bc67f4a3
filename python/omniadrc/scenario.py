"""Scenario files: loading (``tomllib``), command-line overrides, validation by the simulator.

A scenario is a dict with the structure of a TOML file of the repository's ``scenarios/`` (tables
``robot``, ``reference``, ``observer``, ``controller``, ``limits``, ``plant``, ``estimator``,
``disturbance``, ``measurement``, ``run``; every field optional, defaults documented in
``crates/omniadrc-sim/src/scenario.rs`` and in the shipped files). Python only reads the file
and edits the dict; the simulator (Rust) validates it, and an unknown or ill-typed field is a
``ValueError`` naming its dotted path.
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omniadrc import _native

__all__ = [
    "scenario_names",
    "load_scenario",
    "apply_overrides",
    "validate_scenario",
    "with_mismatch",
    "OVERRIDE_FIELDS",
]

#: Where each command-line override goes in the scenario (dotted path), for the help texts.
OVERRIDE_FIELDS = {
    "controller": "controller.kind",
    "tau": "controller.delay (and the plant's delay, which follows it)",
    "order": "observer.order",
    "k": "controller.tracking_gain",
    "discretization": "observer.discretization",
    "disturbance": "disturbance (a preset of the simulator)",
    "noise": "measurement.position_noise",
    "duration": "run.duration",
    "seed": "run.seed",
    "predictor": "predictor.mode (auto, taylor, fixed)",
    "predictor_terms": "predictor.terms (sets predictor.mode = fixed)",
    "predictor_filter": "predictor.filter, rad/s (sets predictor.mode = fixed)",
    "predictor_outer_filter": "predictor.outer_filter, rad/s (sets predictor.mode = fixed)",
    "predictor_oscillator": "predictor.oscillator, rad/s (0 = none): a constant-plus-oscillator "
    "disturbance model, predicted exactly over tau",
    "start": "start.reference (curve, blend)",
    "error_prediction": "controller.error_prediction (exponential, in-flight)",
    "command_filter": "controller.command_filter, rad/s (0 = none): a first-order low-pass on "
    "the feedback part of the proposed command",
    "mismatch": "plant delay = tau (1 + m): plant.delay's nominal (or constant value)",
    "estimate_delay": "controller.delay_estimation (present: the delay is learnt online; "
    "--tau is then the plant's delay only)",
    "tau_guess": "controller.delay_estimation.initial and controller.delay (the guess)",
}


def scenario_names() -> list[str]:
    """Names of the shipped scenarios, sorted: the files of the repository's ``scenarios/``
    folder, compiled into the native module (``_native.builtin_scenario_text``)."""
    return sorted(_native.builtin_scenario_names())


def load_scenario(name_or_path: str | os.PathLike[str]) -> dict[str, Any]:
    """Reads a scenario: a shipped name (``paper-experiment``) or a path to a TOML file.

    Raises ``ValueError`` for an unknown name or invalid TOML, ``OSError`` for an unreadable
    file. The dict is returned as parsed (not yet validated: see :func:`validate_scenario`).
    """
    text_name = os.fspath(name_or_path)
    path = Path(text_name)
    if path.suffix == ".toml" or os.sep in text_name or path.exists():
        if not path.is_file():
            raise ValueError(f"scenario file {text_name!r} does not exist")
        data = path.read_bytes()
        origin = text_name
    else:
        if text_name not in scenario_names():
            names = ", ".join(scenario_names())
            raise ValueError(
                f"unknown scenario {text_name!r}: not a file, and not one of {names}"
            )
        data = _native.builtin_scenario_text(text_name).encode("utf-8")
        origin = f"{text_name}.toml"
    try:
        return tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{origin}: invalid TOML: {exc}") from None


def _table(scenario: dict[str, Any], name: str) -> dict[str, Any]:
    table = scenario.setdefault(name, {})
    if not isinstance(table, dict):
        raise ValueError(f"scenario field {name}: must be a table, got {type(table).__name__}")
    return table


def apply_overrides(
    scenario: Mapping[str, Any],
    *,
    controller: str | None = None,
    tau: float | None = None,
    order: int | None = None,
    k: float | list[float] | None = None,
    discretization: str | None = None,
    disturbance: str | None = None,
    noise: float | None = None,
    duration: float | None = None,
    seed: int | None = None,
    predictor: str | None = None,
    predictor_terms: int | None = None,
    predictor_filter: float | None = None,
    predictor_outer_filter: float | None = None,
    predictor_oscillator: float | None = None,
    start: str | None = None,
    mismatch: float | None = None,
    error_prediction: str | None = None,
    command_filter: float | None = None,
    estimate_delay: bool | None = None,
    tau_guess: float | None = None,
) -> dict[str, Any]:
    """A copy of ``scenario`` with the given values set (None leaves a value as it is).

    See :data:`OVERRIDE_FIELDS` for where each goes. ``tau`` moves the plant's delay with the
    controller's (the simulator's rule: a constant plant delay becomes τ, a jitter model's
    nominal follows). ``disturbance`` replaces the scenario's disturbance with the simulator's
    preset of that name (``none``, ``constant``, ``sinusoid``, ``step``, ``slope``,
    ``random-walk``). ``predictor_terms`` / ``predictor_filter`` / ``predictor_outer_filter``
    switch the predictor to ``fixed`` (other fixed values from the file, else p terms and no
    filter); ``predictor_oscillator`` sets ``predictor.oscillator`` in any mode. ``mismatch`` m
    makes the plant's delay ``τ (1 + m)`` while the controller keeps τ: a jitter model's
    nominal, otherwise a constant. When the controller learns the delay, τ is ``tau`` (when
    given), not the controller's starting guess.

    ``estimate_delay`` turns on the online delay estimation (``[controller.delay_estimation]``,
    defaults for what the file does not give). Then ``tau`` sets the plant's delay only and the
    controller starts from ``tau_guess`` (else the estimation's ``initial``, else the file's
    ``controller.delay``); ``controller.delay`` becomes the guess on the sample grid.
    ``tau_guess`` without ``estimate_delay`` (and without estimation in the file) is an error.
    """
    s = copy.deepcopy(dict(scenario))
    if controller is not None:
        _table(s, "controller")["kind"] = controller
    if order is not None:
        _table(s, "observer")["order"] = order
    if k is not None:
        _table(s, "controller")["tracking_gain"] = k
    if discretization is not None:
        _table(s, "observer")["discretization"] = discretization
    if disturbance is not None:
        s["disturbance"] = _native.disturbance_preset(disturbance)
    if noise is not None:
        _table(s, "measurement")["position_noise"] = noise
    if duration is not None:
        _table(s, "run")["duration"] = duration
    if seed is not None:
        _table(s, "run")["seed"] = seed
    if predictor is not None:
        _table(s, "predictor")["mode"] = predictor
    for key, value in (
        ("terms", predictor_terms), ("filter", predictor_filter),
        ("outer_filter", predictor_outer_filter),
    ):
        if value is not None:
            table = _table(s, "predictor")
            table["mode"] = "fixed"
            table[key] = value
    if predictor_oscillator is not None:
        _table(s, "predictor")["oscillator"] = predictor_oscillator
    if start is not None:
        _table(s, "start")["reference"] = start
    if error_prediction is not None:
        _table(s, "controller")["error_prediction"] = error_prediction
    if command_filter is not None:
        _table(s, "controller")["command_filter"] = command_filter
    controller_table = _table(s, "controller")
    if estimate_delay:
        estimation = controller_table.get("delay_estimation")
        controller_table["delay_estimation"] = dict(estimation) if isinstance(
            estimation, dict
        ) else {}
    estimating = isinstance(controller_table.get("delay_estimation"), dict)
    if tau_guess is not None and not estimating:
        raise ValueError("--tau-guess needs --estimate-delay (or [controller.delay_estimation])")
    if estimating:
        estimation = controller_table["delay_estimation"]
        guess = tau_guess
        if guess is None:
            guess = estimation.get("initial", controller_table.get("delay", 0.0))
        if not (isinstance(guess, int | float) and math.isfinite(guess) and guess >= 0.0):
            raise ValueError(f"tau_guess must be a finite number of seconds >= 0, got {guess!r}")
        if tau is not None:
            s = _with_plant_delay(s, float(tau))
        ts = float(_table(s, "run").get("sample_time", 0.005))
        _table(s, "controller")["delay"] = round(float(guess) / ts) * ts
        _table(s, "controller")["delay_estimation"]["initial"] = float(guess)
    elif tau is not None:
        s = _native.scenario_with_delay(s, tau)
    if mismatch is not None:
        # Against the τ asked for (learning the delay, the controller's is only the guess).
        s = with_mismatch(s, mismatch, tau=tau)
    return s


def _with_plant_delay(scenario: dict[str, Any], value: float) -> dict[str, Any]:
    """``scenario`` with the plant's delay set to ``value`` s explicitly (a jitter model keeps
    its spread around it, any other model becomes a constant), whatever the controller
    assumes."""
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"tau must be a finite number of seconds >= 0, got {value!r}")
    plant = _table(scenario, "plant")
    model = plant.get("delay")
    if isinstance(model, dict) and model.get("kind") == "jitter":
        plant["delay"] = {**model, "nominal": value}
    else:
        plant["delay"] = {"kind": "constant", "value": value}
    return scenario


def with_mismatch(
    scenario: Mapping[str, Any], mismatch: float, *, tau: float | None = None
) -> dict[str, Any]:
    """A copy of ``scenario`` whose plant delay is ``τ (1 + mismatch)`` (τ = ``tau`` s, else
    the controller's delay), the controller unchanged: a jitter model keeps its spread around
    the new nominal, any other model becomes a constant. ``mismatch`` must be > −1."""
    if not (isinstance(mismatch, int | float) and mismatch > -1.0):
        raise ValueError(f"mismatch must be a number > -1, got {mismatch!r}")
    s = copy.deepcopy(dict(scenario))
    if tau is None:
        tau = float(_table(s, "controller").get("delay", 0.0))
    plant = _table(s, "plant")
    model = plant.get("delay")
    value = tau * (1.0 + float(mismatch))
    if isinstance(model, dict) and model.get("kind") == "jitter":
        plant["delay"] = {**model, "nominal": value}
    else:
        plant["delay"] = {"kind": "constant", "value": value}
    return s


def validate_scenario(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The scenario validated by the simulator, every default filled in (``ValueError``
    naming the field otherwise)."""
    return _native.normalize_scenario(dict(scenario))
