"""Tune the proposed controller for one delay: observer, gain, predictor, command filter.

The search (seeded random sampling, then local refinement around the best candidates) varies
the observer's ω_n, ζ and p_d (and its order p with ``--orders``), the tracking gain K, the
predictor (Taylor terms q, the low-pass on the derivative terms, the outer low-pass, or a
constant-plus-oscillator disturbance model whose frequency is searched within a factor 3 of
the disturbance's frequency, identified first in a run of the scenario's own design, or of
the guess ``predictor.disturbance_frequency`` when the run shows no clear oscillation), the
tracking-error prediction (the paper's
``exponential`` or ``in-flight``) and the cut-off of the command filter
(``controller.command_filter``, 0 = none). Every candidate is simulated on the training seeds at the
delays τ(1 − m), τ and τ(1 + m) of the plant (``--mismatch m``; the controller starts from τ),
on Dask: a ``LocalCluster`` on this machine's cores, or the cluster at ``--scheduler``.

With a mismatch to tolerate (m > 0, the default 0.3) the tuned design learns the delay online
(``[controller.delay_estimation]``, started from τ, bounded to ``[τ(1 − m)/1.25, τ(1 + m)·1.25]``;
the search also picks the amplitude of its probing doublets, 0 included). A fixed-delay design
cannot be both close to the floor and tolerant of ±30 %: the observer is fed the commands of the
assumed delay, the difference enters the disturbance estimate and the predictor feeds it back
(docs/method.md §4), so the designs near the floor at τ = 1 s diverge at ±30 %, and the design
that survives ±30 % is several times the floor. Learning the delay removes the difference
itself; measured, the matched accuracy is that of the fixed design, and ±30 % costs what the
longer or shorter delay costs physically (about 1.4 × at τ(1 + m)). ``--fixed-delay`` keeps the
delay fixed and makes the design tolerate the mismatch by itself; ``--mismatch 0`` tunes a
fixed-delay design for the matched delay only.
The three best designs are then checked on more seeds (``--check-seeds``) at the same delays,
and the first of them whose runs neither diverge nor come near the divergence threshold is
kept: a divergence that one seed in eight shows escapes two training seeds. That design is
evaluated on the held-out seeds, which neither the search nor the check saw, and written as a
complete scenario file ``DIR/tuned.toml`` that ``omniadrc simulate --scenario DIR/tuned.toml``
runs.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import time
from pathlib import Path
from typing import Any

from omniadrc import _native
from omniadrc.commands.simulate import json_safe
from omniadrc.commands.sweep import int_list
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario, with_mismatch

NAME = "tune"
HELP = "tune observer, gain, predictor, command filter for one delay (Dask); writes DIR/tuned.toml"

#: Designs evaluated by default (about a minute on two cores at τ = 1 s, 100 s runs).
DEFAULT_BUDGET = 96
#: Weight λ of the command roughness in the objective, s² (m of error per m/s² of effort).
DEFAULT_EFFORT_WEIGHT = 1e-3
#: Held-out seeds of the final report by default: 16 (a few seconds of the run; see
#: ``--holdout-seeds``).
HOLDOUT_SEEDS = list(range(101, 117))
#: The tracking-error predictions searched (controller.error_prediction).
ERROR_PREDICTIONS = ("exponential", "in-flight")
#: The check after the search: the FINALISTS best designs run on CHECK_SEEDS at every delay of
#: the objective. A design whose runs stay under CHECK_PEAK_SHARE of the divergence threshold
#: on all of them passes. Two training seeds cannot see a divergence that one seed in eight
#: shows: at τ = 2 s on lab-disturbed, K = 13 with ζ = 0.2 diverged on 2 of 16 held-out seeds
#: with the plant at 0.7 τ (peak errors 0.55-0.98 m against the threshold's 1 m; K = 7: 0.31-
#: 0.61 m, none diverged), and passed both training seeds.
FINALISTS = 3
CHECK_SEEDS = list(range(51, 59))
CHECK_PEAK_SHARE = 0.8
#: Cost of a run that diverged, m.
DIVERGED_COST = 1.0
#: Margin of the delay estimation's bounds beyond the mismatch to tolerate: the estimate may
#: range over [τ(1 − m)/margin, τ(1 + m)·margin].
ESTIMATION_MARGIN = 1.25
#: The probing amplitude of the starting designs, m/s (0.25 × the estimator's default: at
#: τ = 0.2–2 s on lab-disturbed it costs 0.5–16 % of the matched error, 0.02 m/s 3–150 %).
START_PROBE_AMPLITUDE = 0.005
#: The command filter's cut-off of the starting design, as a multiple of its tracking gain K
#: (``controller.command_filter`` = 5 K rad/s: the nominal loop ``s² + ω_c s + K ω_c`` then
#: has damping 1.1; docs/method.md §5, "A command filter").
START_COMMAND_FILTER_PER_GAIN = 5.0
#: The oscillator's frequency is searched within this factor of the frequency identified in a
#: run (or of the scenario's guess).
PRIOR_RANGE = 3.0
#: The damping ζ of the observer's slow pair in the oscillator family's starting designs (on
#: lab-disturbed at τ = 0.5 s, with the model at the disturbance's frequency: 1.48 × the floor
#: at ζ = 0.2, 1.55 × at ζ = 1; docs/method.md §7).
START_OSCILLATOR_DAMPING = 0.2
#: The tracking gain of the noise-limited starting design per rad/s of the observer's fast
#: pole p_d (1/s per rad/s), and its command filter's cut-off per 1/s of gain. A
#: linear-Gaussian model of the loop with only the random walk and the sensor noise (which the
#: simulator matches to 1 %; tests/test_oracles.py) puts the best K for the default objective
#: at 13-14 1/s, about 0.7 p_d for the starting design's p_d ≈ 19 rad/s, with ω_c ≈ 1.1 K, at
#: τ = 0.5 s and at 1 s alike: the noise the observer passes, not τ, limits K (docs/method.md
#: §7, "The front no design can cross"). 1.5 K keeps the filter's loop a little better damped.
START_GAIN_PER_POLE = 0.7
START_NOISE_LIMITED_FILTER_PER_GAIN = 1.5
#: The largest K m τ of the noise-limited start (dimensionless): the loop runs with the whole
#: mismatch m τ until the delay is learnt (3-4 s). At τ = 2 s, m = 0.3 on lab-disturbed, K = 10
#: (K m τ = 6) diverged on 5 of 16 held-out seeds with the plant at 0.7 τ, K = 7 (4.2) on none,
#: and at τ = 1 s K = 13 (4) on none.
START_MAX_GAIN_TIMES_MISMATCH = 4.0
#: The range of the damping ζ the search may reach.
MIN_DAMPING = 0.05
MAX_DAMPING = 4.0

OBJECTIVE = (
    "objective (minimised): the mean over the training seeds and the plant delays "
    "tau(1-m), tau, tau(1+m) of  e + lambda * r,  where e = sqrt((ex^2 + ey^2)/2) is the steady "
    "(second-half) position RMSE per axis, m, and r = sqrt((rx^2 + ry^2)/2) the steady RMS rate "
    "of change of the command, m/s^2 (lambda = --effort-weight, s^2); a run that diverges costs "
    f"{DIVERGED_COST:g} m. With m > 0 the controller learns the delay online, started from tau "
    "(--fixed-delay: it keeps tau). The best designs are then checked on --check-seeds at the "
    "same delays; the first with no run diverging or peaking above "
    f"{CHECK_PEAK_SHARE:g} x run.divergence_threshold is kept."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``omniadrc tune``."""
    parser.description = (__doc__ or "").strip().splitlines()[0] + " " + OBJECTIVE
    parser.add_argument(
        "--scenario", default="lab-disturbed", metavar="NAME|FILE",
        help="scenario to tune on (default lab-disturbed)",
    )
    parser.add_argument(
        "--tau", type=float, default=None, metavar="S",
        help="the delay to tune for, s (default: the scenario's controller.delay)",
    )
    parser.add_argument(
        "--out", default="out/tune", metavar="DIR", help="output directory (default out/tune)"
    )
    parser.add_argument(
        "--budget", type=int, default=DEFAULT_BUDGET, metavar="N",
        help=f"candidate designs evaluated (default {DEFAULT_BUDGET})",
    )
    parser.add_argument(
        "--scheduler", default=None, metavar="ADDRESS",
        help="Dask scheduler, e.g. tcp://host:8786 (default: a LocalCluster on this machine)",
    )
    parser.add_argument(
        "--mismatch", type=float, default=0.3, metavar="M",
        help="relative delay mismatch in the objective: plant delays tau(1-M), tau, tau(1+M) "
        "(default 0.3; 0 = matched only); with M > 0 the design learns the delay online "
        "within [tau(1-M)/1.25, tau(1+M)*1.25]",
    )
    parser.add_argument(
        "--fixed-delay", action="store_true",
        help="keep the controller's delay fixed at tau (no online estimation): the design "
        "must tolerate the mismatch by itself (default with --mismatch > 0: the design learns "
        "the delay online)",
    )
    parser.add_argument(
        "--board", action="store_true",
        help="the design must run on the board: the delay and the bounds of its estimate "
        f"within the board's delay line ({_native.BOARD_DELAY_CAPACITY} samples, 1.28 s at "
        "200 Hz; the upper bound is cut there), checked by the board's configuration check "
        "before the search and on the written file",
    )
    parser.add_argument(
        "--orders", type=int_list, default=None, metavar="LIST",
        help="observer orders p to search (default: the scenario's p only)",
    )
    parser.add_argument(
        "--train-seeds", type=int_list, default=[1, 2], metavar="LIST",
        help="seeds of the search (default 1,2)",
    )
    parser.add_argument(
        "--holdout-seeds", type=int_list, default=HOLDOUT_SEEDS, metavar="LIST",
        help="seeds of the final report, never used by the search (default 101:116:1, "
        "16 seeds: one run's steady RMSE varies by about 10 %% from seed to seed, so the "
        "report's standard error, also printed, is about 2 %%)",
    )
    parser.add_argument(
        "--check-seeds", type=int_list, default=CHECK_SEEDS, metavar="LIST",
        help=f"seeds of the check of the {FINALISTS} best designs at every delay of the "
        "objective: the first (by objective) with no run diverging and no peak position error "
        f"above {CHECK_PEAK_SHARE:g} x run.divergence_threshold is the design (default "
        f"{','.join(map(str, CHECK_SEEDS))}; never the held-out seeds)",
    )
    parser.add_argument(
        "--effort-weight", type=float, default=DEFAULT_EFFORT_WEIGHT, metavar="LAMBDA",
        help=f"weight of the command roughness, s^2 (default {DEFAULT_EFFORT_WEIGHT:g})",
    )
    parser.add_argument(
        "--seed", type=int, default=0, metavar="N", help="seed of the search itself (default 0)"
    )
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S",
        help="simulated time per run, s (default: the scenario's)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


# -- candidates --------------------------------------------------------------------------------


def _log_uniform(rng: random.Random, lo: float, hi: float) -> float:
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def _sample(rng: random.Random, orders: list[int], prior: float) -> dict[str, Any]:
    """A random design. Half the candidates model the disturbance as a constant plus an
    oscillator (``predictor.oscillator``), its frequency log-uniform within a factor
    ``PRIOR_RANGE`` of ``prior`` (the frequency identified in a run, or the scenario's
    ``predictor.disturbance_frequency``); those use the in-flight law, whose gain is not
    capped by 1/(e tau), and may use slower observers with a wider spread of poles (p_d /
    omega_n up to 100) and lighter damping of the slow pair (ζ from 0.1)."""
    p = rng.choice(orders)
    oscillator = rng.random() < 0.5
    wn = _log_uniform(rng, 0.1 if oscillator else 0.3, 6.0)
    ratio = _log_uniform(rng, 1.5, 100.0 if oscillator else 20.0)
    return {
        "order": p,
        "natural_frequency": wn,
        "damping": _log_uniform(rng, 0.1 if oscillator else 0.5, 2.0),
        "extra_pole": wn * ratio,
        "tracking_gain": _log_uniform(rng, 0.5, 10.0) if oscillator
        else _log_uniform(rng, 0.2, 3.0),
        "terms": rng.randint(1, p),
        "filter": 0.0 if rng.random() < 0.3 else _log_uniform(rng, 0.5, 30.0),
        "outer_filter": 0.0 if rng.random() < 0.3 else _log_uniform(rng, 0.2, 20.0),
        "error_prediction": "in-flight" if oscillator else rng.choice(ERROR_PREDICTIONS),
        "oscillator": _log_uniform(rng, prior / PRIOR_RANGE, prior * PRIOR_RANGE)
        if oscillator else 0.0,
        "probe_amplitude": 0.0 if rng.random() < 0.3 else _log_uniform(rng, 0.001, 0.02),
        "command_filter": 0.0 if rng.random() < 0.3 else _log_uniform(rng, 5.0, 100.0),
    }


def _oscillator_start(
    order: int, prior: float, tau: float, probe: float, noise_limited: bool = False,
    mismatch: float = 0.0,
) -> dict[str, Any]:
    """An oscillator-family starting design (a heuristic the search refines): the model's
    frequency at ``prior`` (the frequency identified in a run, or the scenario's guess), the
    observer's slow pair there too and lightly damped (ω_n = prior, ζ =
    ``START_OSCILLATOR_DAMPING``: a faster pair splits the random walk's steps between the
    constant and the oscillator, whose predicted rotation then differentiates the walk; a
    lightly damped one learns the oscillation slowly, trusting its model), p_d = 60 ω_n, the
    in-flight law (whose gain is not capped by 1/(e τ)), probing with ``probe`` m/s when the
    delay is learnt. The gain: K = 4/τ with the command filtered at 5 K, or with
    ``noise_limited`` the gain the measurement noise allows, K = ``START_GAIN_PER_POLE`` p_d
    with ω_c = ``START_NOISE_LIMITED_FILTER_PER_GAIN`` K (docs/method.md §7, "The front no
    design can cross"), at most ``START_MAX_GAIN_TIMES_MISMATCH`` / (m τ) for a mismatch m
    to tolerate (until the delay is learnt the loop runs with the whole mismatch m τ)."""
    pole = 60.0 * prior
    if noise_limited:
        gain = START_GAIN_PER_POLE * pole
        if mismatch > 0 and tau > 0:
            gain = min(gain, START_MAX_GAIN_TIMES_MISMATCH / (mismatch * tau))
        cutoff = START_NOISE_LIMITED_FILTER_PER_GAIN * gain
    else:
        gain = 4.0 / tau if tau > 0 else 1.0
        cutoff = START_COMMAND_FILTER_PER_GAIN * gain
    return {
        "order": order,
        "natural_frequency": prior,
        "damping": START_OSCILLATOR_DAMPING,
        "extra_pole": pole,
        "tracking_gain": gain,
        "terms": 1,
        "filter": 0.0,
        "outer_filter": 0.0,
        "error_prediction": "in-flight",
        "oscillator": prior,
        "probe_amplitude": probe,
        "command_filter": cutoff,
    }


def identify_disturbance_frequency(
    scenario: dict[str, Any], guess: float, seed: int
) -> dict[str, Any] | None:
    """The dominant frequency of the disturbance, rad/s, found in a run of the scenario's own
    design (seed ``seed``): ``_native.identify_oscillation`` on the x and y disturbance
    estimates after the first tenth of the run, within a factor ``PRIOR_RANGE`` of ``guess``
    (the scenario's ``predictor.disturbance_frequency``). The estimate, not the simulated
    disturbance, is what is read: a board's telemetry carries the same series. The run is at
    the scenario's delay, or, where its design does not survive that delay (the shipped
    defaults diverge beyond 1–2 s), at no delay: the disturbance is the same, and the observer
    estimates it as well. ``None`` when no run survives or the range holds no clear
    oscillation (the search then starts from ``guess``)."""
    s = dict(scenario)
    s["run"] = {**scenario["run"], "seed": seed}
    s = validate_scenario(s)
    result = _native.simulate_batch([s], False)[0]
    if result["metrics"]["diverged"] and s["controller"]["delay"] > 0:
        result = _native.simulate_batch([_native.scenario_with_delay(s, 0.0)], False)[0]
    if result["metrics"]["diverged"]:
        return None
    t = result["t"]
    keep = t >= t[0] + 0.1 * (t[-1] - t[0])
    try:
        return _native.identify_oscillation(
            t[keep], result["disturbance_estimate"][keep][:, :2],
            guess / PRIOR_RANGE, guess * PRIOR_RANGE,
        )
    except ValueError:
        # A run too short to hold three periods of anything in the range: nothing to find.
        return None


def _mutate(
    rng: random.Random, c: dict[str, Any], orders: list[int], prior: float
) -> dict[str, Any]:
    out = dict(c)
    for key in ("natural_frequency", "tracking_gain", "damping"):
        out[key] = c[key] * math.exp(rng.gauss(0.0, 0.25))
    out["damping"] = min(max(out["damping"], MIN_DAMPING), MAX_DAMPING)
    ratio = c["extra_pole"] / c["natural_frequency"] * math.exp(rng.gauss(0.0, 0.25))
    out["extra_pole"] = out["natural_frequency"] * max(ratio, 1.2)
    if rng.random() < 0.15:
        out["order"] = rng.choice(orders)
    if rng.random() < 0.3:
        out["terms"] = c["terms"] + rng.choice((-1, 1))
    out["terms"] = min(max(out["terms"], 1), out["order"])
    if rng.random() < 0.1:
        out["error_prediction"] = rng.choice(ERROR_PREDICTIONS)
    for key in ("filter", "outer_filter"):
        if rng.random() < 0.1:
            out[key] = 0.0 if c[key] > 0 else 2.0
        elif c[key] > 0:
            out[key] = c[key] * math.exp(rng.gauss(0.0, 0.3))
    osc = c.get("oscillator", 0.0)
    if rng.random() < 0.1:
        out["oscillator"] = 0.0 if osc > 0 else prior
    elif osc > 0:
        # Fine steps as well as coarse ones: 3.5 % off the disturbance's frequency costs 3-4 %
        # of the error (docs/method.md §7).
        out["oscillator"] = osc * math.exp(rng.gauss(0.0, rng.choice((0.02, 0.1))))
    cutoff = c.get("command_filter", 0.0)
    if rng.random() < 0.1:
        out["command_filter"] = (
            0.0 if cutoff > 0 else START_COMMAND_FILTER_PER_GAIN * out["tracking_gain"]
        )
    elif cutoff > 0:
        out["command_filter"] = cutoff * math.exp(rng.gauss(0.0, 0.3))
    probe = c.get("probe_amplitude", 0.0)
    if rng.random() < 0.1:
        out["probe_amplitude"] = 0.0 if probe > 0 else START_PROBE_AMPLITUDE
    elif probe > 0:
        out["probe_amplitude"] = probe * math.exp(rng.gauss(0.0, 0.3))
    return out


def _baseline(scenario: dict[str, Any]) -> dict[str, Any]:
    """The scenario's own design, with its predictor settings resolved."""
    o = scenario["observer"]
    k = scenario["controller"]["tracking_gain"]
    ps = _native.predictor_settings(scenario)
    return {
        "order": o["order"],
        "natural_frequency": o["natural_frequency"],
        "damping": o["damping"],
        "extra_pole": o["extra_pole"],
        "tracking_gain": k if isinstance(k, int | float) else float(sum(k) / len(k)),
        "terms": int(ps["terms"][0]),
        "filter": float(ps["filter"][0]),
        "outer_filter": float(ps["outer_filter"][0]),
        "error_prediction": scenario["controller"].get("error_prediction", "exponential"),
        "oscillator": float(scenario.get("predictor", {}).get("oscillator", 0.0)),
        "probe_amplitude": START_PROBE_AMPLITUDE,
        "command_filter": float(scenario["controller"].get("command_filter", 0.0)),
    }


def estimation_bounds(
    tau: float, mismatch: float, sample_time: float = 0.005, capacity: int | None = None
) -> tuple[float, float]:
    """The range ``[τ(1 − m)/margin, τ(1 + m)·margin]`` (s) a tuned design's delay estimate may
    take, for the delay τ (s) and the mismatch m to tolerate (``ESTIMATION_MARGIN``); the upper
    end at most what a delay line of ``capacity`` samples (default the host's,
    ``_native.HOST_DELAY_CAPACITY``; the board's is ``_native.BOARD_DELAY_CAPACITY``) lets an
    estimate reach at ``sample_time`` (s): ``capacity − 1`` samples."""
    if capacity is None:
        capacity = _native.HOST_DELAY_CAPACITY
    longest = (capacity - 1) * sample_time
    return (
        tau * (1.0 - mismatch) / ESTIMATION_MARGIN,
        min(tau * (1.0 + mismatch) * ESTIMATION_MARGIN, longest),
    )


def apply_params(
    scenario: dict[str, Any], params: dict[str, Any], estimation: tuple[float, float] | None = None
) -> dict[str, Any]:
    """The scenario with a candidate's design (predictor ``fixed``), validated.

    With ``estimation`` = (min, max), s, the controller learns the delay online within those
    bounds, started from the scenario's ``controller.delay``, probing with the candidate's
    ``probe_amplitude`` (m/s); without it the delay is fixed (any estimation of the file is
    switched off)."""
    s = json.loads(json.dumps(scenario))
    s["controller"].pop("delay_estimation", None)
    if estimation is not None:
        lo, hi = estimation
        s["controller"]["delay_estimation"] = {
            "initial": s["controller"]["delay"], "min": lo, "max": hi,
            "probe_amplitude": params.get("probe_amplitude", 0.0),
        }
    s["observer"].update(
        order=params["order"], natural_frequency=params["natural_frequency"],
        damping=params.get("damping", s["observer"]["damping"]), extra_pole=params["extra_pole"],
    )
    s["controller"]["kind"] = "proposed"
    s["controller"]["tracking_gain"] = params["tracking_gain"]
    s["controller"]["error_prediction"] = params["error_prediction"]
    s["controller"]["command_filter"] = params.get("command_filter", 0.0)
    s.setdefault("predictor", {}).update(
        mode="fixed", terms=params["terms"], filter=params["filter"],
        outer_filter=params["outer_filter"], oscillator=params.get("oscillator", 0.0),
    )
    return validate_scenario(s)


def _runs(scenario: dict[str, Any], seeds: list[int], mismatches: list[float]) -> list[dict]:
    out = []
    for m in mismatches:
        for seed in seeds:
            s = dict(scenario)
            s["run"] = {**scenario["run"], "seed": seed}
            out.append(validate_scenario(with_mismatch(s, m)) if m else s)
    return out


def _run_cost(metrics: dict[str, Any], weight: float) -> float:
    st = metrics["rmse_steady"]
    if metrics["diverged"] or not all(math.isfinite(st[a]) for a in ("x", "y")):
        return DIVERGED_COST
    e = math.sqrt((st["x"] ** 2 + st["y"] ** 2) / 2.0)
    ef = metrics["effort_steady"]
    r = math.sqrt((ef["x"] ** 2 + ef["y"] ** 2) / 2.0)
    return min(e + weight * r, DIVERGED_COST)


def _distinct(designs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The designs in their order, each once (a mutation may reproduce a design)."""
    seen: list[dict[str, Any]] = []
    for d in designs:
        if all(d != e for e in seen):
            seen.append(d)
    return seen


def check_verdict(metrics: list[dict[str, Any]], threshold: float) -> dict[str, Any]:
    """A finalist's check: ``runs``, ``diverged`` (runs), ``peak`` (the largest peak position
    error of the runs that did not diverge, worse of x and y, m; None if all diverged) and
    ``passed``: no run diverged and every peak is at most ``CHECK_PEAK_SHARE`` × ``threshold``
    (m, the scenario's ``run.divergence_threshold``)."""
    diverged = sum(1 for m in metrics if m["diverged"])
    peaks = [max(m["peak"]["x"], m["peak"]["y"]) for m in metrics if not m["diverged"]]
    peak = max(peaks) if peaks else None
    passed = diverged == 0 and peak is not None and peak <= CHECK_PEAK_SHARE * threshold
    return {"runs": len(metrics), "diverged": diverged, "peak": peak, "passed": passed}


def choose_checked(verdicts: list[dict[str, Any]]) -> int:
    """The index of the design to keep: the first finalist (they come in the order of the
    objective) that passed its check; if none did, the one with the fewest diverged runs, then
    the smallest peak, then the first."""
    for i, v in enumerate(verdicts):
        if v["passed"]:
            return i
    return min(
        range(len(verdicts)),
        key=lambda i: (verdicts[i]["diverged"], verdicts[i]["peak"] is None,
                       verdicts[i]["peak"] or 0.0, i),
    )


def _summary(metrics: list[dict[str, Any]]) -> dict[str, Any]:
    """RMS over runs of the steady RMSE and effort per axis; divergences counted.

    ``rmse_steady_se``: the standard error of that RMS, ``R = √(mean eᵢ²)``, by the delta
    method, ``se(R) = sd(eᵢ²) / (2 R √n)`` (n runs that did not diverge; None for n < 2). It
    says how far another set of seeds may put the figure."""
    ok = [m for m in metrics if not m["diverged"]]
    out: dict[str, Any] = {"runs": len(metrics), "diverged": len(metrics) - len(ok)}
    for key in ("rmse_steady", "effort_steady"):
        out[key] = {
            a: (math.sqrt(sum(m[key][a] ** 2 for m in ok) / len(ok)) if ok else None)
            for a in ("x", "y", "psi")
        }
    out["rmse_steady_se"] = {a: _rms_standard_error([m["rmse_steady"][a] for m in ok])
                             for a in ("x", "y", "psi")}
    return out


def _rms_standard_error(values: list[float]) -> float | None:
    """Standard error of ``√(mean vᵢ²)`` over ``values`` (see :func:`_summary`)."""
    n = len(values)
    if n < 2:
        return None
    squares = [v * v for v in values]
    mean = sum(squares) / n
    if mean <= 0.0:
        return 0.0
    sd = math.sqrt(sum((q - mean) ** 2 for q in squares) / (n - 1))
    return sd / (2.0 * math.sqrt(mean) * math.sqrt(n))


# -- the command -------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    """Search, evaluate on the held-out seeds, write DIR/tuned.toml, report."""
    from tqdm import tqdm

    from omniadrc.cluster import open_client, run_batches

    if args.budget < 1:
        raise ValueError(f"--budget must be at least 1, got {args.budget}")
    if not (0.0 <= args.mismatch < 1.0):
        raise ValueError(f"--mismatch must be in [0, 1), got {args.mismatch}")
    if args.effort_weight < 0 or not math.isfinite(args.effort_weight):
        raise ValueError(f"--effort-weight must be finite and >= 0, got {args.effort_weight}")
    if set(args.train_seeds) & set(args.holdout_seeds):
        raise ValueError("--train-seeds and --holdout-seeds must not share a seed")
    if not args.check_seeds:
        raise ValueError("--check-seeds needs at least one seed")
    if set(args.check_seeds) & set(args.holdout_seeds):
        raise ValueError("--check-seeds and --holdout-seeds must not share a seed")
    started = time.perf_counter()
    base = load_scenario(args.scenario)
    scenario = validate_scenario(
        apply_overrides(base, tau=args.tau, duration=args.duration, controller="proposed")
    )
    tau = scenario["controller"]["delay"]
    sample_time = scenario["run"]["sample_time"]
    capacity = _native.BOARD_DELAY_CAPACITY if args.board else _native.HOST_DELAY_CAPACITY
    orders = args.orders or [scenario["observer"]["order"]]
    if any(not 1 <= p <= 6 for p in orders):
        raise ValueError(f"--orders must be in 1..6, got {orders}")
    mismatches = [0.0] if args.mismatch == 0 else [-args.mismatch, 0.0, args.mismatch]
    rng = random.Random(args.seed)
    guess = float(scenario.get("predictor", {}).get("disturbance_frequency", 0.3))
    identified = identify_disturbance_frequency(scenario, guess, args.train_seeds[0])
    prior = identified["frequency"] if identified else guess
    weight = args.effort_weight
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)

    # Nothing to learn at τ = 0 (the commands act at once).
    estimating = args.mismatch > 0 and not args.fixed_delay and tau > 0
    estimation = (
        estimation_bounds(tau, args.mismatch, sample_time, capacity) if estimating else None
    )
    if args.board:
        # The board's own configuration check before the search, on the first design with its
        # delay fixed: a delay the board's line cannot hold is refused here, naming the field
        # (the bounds of the estimate are checked on the written file).
        _native.board_setup(apply_params(scenario, _baseline(scenario)))
    if estimation is not None and estimation[1] < tau:
        # The estimate starts at τ: a line that holds τ but not one sample more (the board's
        # whole line) leaves it no room. Refused before the search, not after its first batch.
        raise ValueError(
            f"a delay estimate can reach at most {estimation[1]:.3f} s here ({capacity - 1} "
            f"samples of {sample_time * 1e3:g} ms: it needs one sample of the "
            f"{capacity}-sample delay line to spare), below tau = {tau:g} s; tune for a shorter "
            "delay, or keep the delay fixed (--fixed-delay)"
        )

    def batch(params: dict[str, Any], seeds: list[int], mism: list[float]) -> list[dict]:
        return _runs(apply_params(scenario, params, estimation), seeds, mism)

    first = max(1, args.budget // 2)
    candidates: list[dict[str, Any]] = []
    if scenario["observer"]["order"] in orders:
        candidates.append(_baseline(scenario))
    candidates.append(_oscillator_start(orders[0], prior, tau, START_PROBE_AMPLITUDE))
    # Probing costs accuracy where the delay is learnt well enough without it.
    candidates.append(_oscillator_start(orders[0], prior, tau, 0.0, noise_limited=True,
                                        mismatch=args.mismatch))
    while len(candidates) < first:
        candidates.append(_sample(rng, orders, prior))
    del candidates[args.budget:]  # a budget smaller than the starting designs
    scored: list[tuple[float, dict[str, Any]]] = []
    # On stderr; tqdm turns itself off when stderr is not a terminal.
    bar = tqdm(total=args.budget, desc="tune", unit="design", disable=None, leave=False)
    with open_client(args.scheduler) as client:

        def evaluate(cands: list[dict[str, Any]]) -> None:
            batches = [batch(c, args.train_seeds, mismatches) for c in cands]
            results = run_batches(client, batches, progress=bar.update)
            for c, res in zip(cands, results, strict=True):
                cost = sum(_run_cost(m, weight) for m in res) / len(res)
                scored.append((cost, c))

        evaluate(candidates)
        while len(scored) < args.budget:
            scored.sort(key=lambda t: t[0])
            top = [c for _, c in scored[:4]]
            n = min(len(top) * 4, args.budget - len(scored))
            evaluate([_mutate(rng, top[i % len(top)], orders, prior) for i in range(n)])
        bar.close()
        scored.sort(key=lambda t: t[0])
        # The check: the best few designs on more seeds at every delay of the objective; the
        # first (by objective) with no run diverging or near it is the design.
        finalists = _distinct([c for _, c in scored])[:FINALISTS]
        checked = run_batches(
            client, [batch(c, args.check_seeds, mismatches) for c in finalists]
        )
        threshold = scenario["run"]["divergence_threshold"]
        verdicts = [check_verdict(res, threshold) for res in checked]
        chosen = choose_checked(verdicts)
        best = finalists[chosen]
        best_cost = next(cost for cost, c in scored if c is best)
        train = run_batches(client, [batch(best, args.train_seeds, [0.0])])[0]
        hold_m = [-args.mismatch, args.mismatch] if args.mismatch else []
        hold = run_batches(
            client, [batch(best, args.holdout_seeds, [m]) for m in [0.0, *hold_m]]
        )

    if not estimating:
        best.pop("probe_amplitude", None)
    tuned = apply_params(scenario, best, estimation)
    tuned["name"] = f"tuned-{scenario.get('name') or 'scenario'}-tau{tau:g}"
    tuned["description"] = f"omniadrc tune on {args.scenario} for tau = {tau:g} s"
    if args.board:
        # The board's own configuration check (ValueError naming the field if it refused).
        _native.board_setup(tuned)
    holdout = _summary(hold[0])
    floor = hold[0][0]["floor"] if hold[0] else {"x": 0.0, "y": 0.0}
    noisy = hold[0][0]["floor_with_noise"] if hold[0] else {"x": 0.0, "y": 0.0}
    result: dict[str, Any] = {
        "scenario": str(args.scenario),
        "tau": tau,
        "params": best,
        "objective": best_cost,
        "train": _summary(train),
        "holdout": holdout,
        "holdout_mismatch": {f"{m:+g}": _summary(h) for m, h in zip(hold_m, hold[1:], strict=True)},
        "floor": {"x": floor["x"], "y": floor["y"]},
        "floor_with_noise": {"x": noisy["x"], "y": noisy["y"]},
        "check": {
            "seeds": args.check_seeds, "peak_limit": CHECK_PEAK_SHARE * threshold,
            "finalists": verdicts, "chosen": chosen,
        },
        "disturbance_frequency": {"guess": guess, "identified": identified, "searched_from": prior},
        "evaluations": len(scored),
        "train_seeds": args.train_seeds,
        "holdout_seeds": args.holdout_seeds,
        "mismatch": args.mismatch,
        "delay": "estimating" if estimating else "fixed",
        "board": bool(args.board),
        "estimation_bounds": list(estimation) if estimation else None,
        "seconds": time.perf_counter() - started,
        "tuned": str(out_dir / "tuned.toml"),
    }
    header = [
        f"# {tuned['name']}: written by omniadrc tune (search seed {args.seed}, "
        f"{len(scored)} designs).",
        "# " + OBJECTIVE.replace("\n", " "),
        f"# Objective of the best design on the training seeds {args.train_seeds}: "
        f"{best_cost:.6g}.",
        f"# Check on the seeds {args.check_seeds} at every delay of the objective: finalist "
        f"{chosen + 1} of {len(finalists)}, "
        + ("passed." if verdicts[chosen]["passed"] else "no finalist passed (the least bad kept)."),
        f"# Held-out seeds {args.holdout_seeds}, matched delay: steady RMSE x "
        f"{_mm(holdout['rmse_steady']['x'])}, y {_mm(holdout['rmse_steady']['y'])}; floor "
        f"sigma sqrt(tau^3/3) = {_mm(floor['x'])}.",
        "# The disturbance's frequency "
        + (f"identified in a run: {prior:.6g} rad/s" if identified
           else f"not identified in a run; searched from the guess {guess:g} rad/s")
        + " (predictor.disturbance_frequency).",
        "# Run it: omniadrc simulate --scenario THIS_FILE",
        "",
    ]
    text = "\n".join(header) + _native.scenario_to_toml(tuned)
    (out_dir / "tuned.toml").write_text(text)
    (out_dir / "tune.json").write_text(json.dumps(json_safe(result), indent=2) + "\n")
    if args.json:
        print(json.dumps(json_safe(result), allow_nan=False))
    else:
        print(_report(result))
    return 0


def _mm(v: float | None) -> str:
    return "–" if v is None else f"{v * 1e3:.3f} mm"


def _pm(se: float | None) -> str:
    """`` ± s.e.`` (mm), or nothing without one."""
    return "" if se is None else f" ± {se * 1e3:.3f}"


def _check_line(c: dict[str, Any]) -> str:
    v = c["finalists"][c["chosen"]]
    peak = "all diverged" if v["peak"] is None else f"peak {v['peak'] * 1e3:.1f} mm"
    verdict = "passed" if v["passed"] else "NO FINALIST PASSED; the least bad kept"
    return (
        f"  check: finalist {c['chosen'] + 1} of {len(c['finalists'])} on seeds "
        f"{','.join(map(str, c['seeds']))}: {v['diverged']} of {v['runs']} runs diverged, "
        f"{peak} (limit {c['peak_limit'] * 1e3:.0f} mm): {verdict}"
    )


def _report(r: dict[str, Any]) -> str:
    p = r["params"]
    lines = [
        f"tuned for tau = {r['tau']:g} s on {r['scenario']} ({r['evaluations']} designs, "
        f"mismatch ±{r['mismatch']:g}, {r['delay']} delay, {r['seconds']:.1f} s)",
        f"  observer p = {p['order']}, omega_n = {p['natural_frequency']:.4g} rad/s, "
        f"zeta = {p['damping']:.3g}, p_d = {p['extra_pole']:.4g} rad/s; "
        f"K = {p['tracking_gain']:.4g} 1/s; predictor "
        f"q = {p['terms']}, filter {p['filter']:.4g} rad/s, outer {p['outer_filter']:.4g} rad/s; "
        f"error prediction {p['error_prediction']}; oscillator "
        f"{p.get('oscillator', 0.0):.4g} rad/s; command filter "
        f"{p.get('command_filter', 0.0):.4g} rad/s"
        + (f"; delay learnt online, probe {p['probe_amplitude']:.3g} m/s"
           if r["delay"] == "estimating" else ""),
        f"  objective (train) {r['objective']:.6g}",
        _check_line(r["check"]),
    ]
    for label, s in (("train", r["train"]), ("holdout", r["holdout"])):
        st, se = s["rmse_steady"], s["rmse_steady_se"]
        lines.append(
            f"  {label:<8} steady RMSE x {_mm(st['x'])}{_pm(se['x'])}, "
            f"y {_mm(st['y'])}{_pm(se['y'])} ({s['runs']} runs, {s['diverged']} diverged)"
        )
    for m, s in r["holdout_mismatch"].items():
        st = s["rmse_steady"]
        lines.append(
            f"  holdout, plant delay tau(1{m}): x {_mm(st['x'])}, y {_mm(st['y'])} "
            f"({s['diverged']} diverged)"
        )
    lines.append(
        f"  floor sigma sqrt(tau^3/3): {_mm(r['floor']['x'])}; with the measurement noise: "
        f"{_mm(r['floor_with_noise']['x'])}"
    )
    lines.append(f"wrote {r['tuned']}")
    return "\n".join(lines)
