"""Report-quality figures (matplotlib, Agg backend) of simulation runs and sweeps.

Every function takes run results as returned by :func:`omniadrc.simulate` (dicts of numpy
arrays: ``t`` (n,), ``pose``/``reference``/``command``… (n, 3)) and writes one PNG. Axes carry
labels with units, every line a legend entry. Nothing here computes control quantities: the
tracking error plotted is the one the simulator returns (``error``, ψ wrapped).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "CONTROLLER_LABELS",
    "plot_run",
    "plot_plane_comparison",
    "plot_experiment",
    "plot_sweep",
]

#: Human-readable names of the controllers (legend entries).
CONTROLLER_LABELS = {
    "proposed": "proposed (ESO + Taylor predictor)",
    "no-prediction": "B0: ADRC without prediction",
    "state-predictor": "B1: model-based state predictor",
    "sub-predictors": "B2: sequential sub-predictors",
}

_STYLE = {
    "figure.dpi": 110,
    "savefig.dpi": 150,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "legend.fontsize": 8,
    "lines.linewidth": 1.4,
}

_COLORS = {
    "reference": "black",
    "proposed": "tab:blue",
    "no-prediction": "tab:orange",
    "state-predictor": "tab:green",
    "sub-predictors": "tab:red",
}


def _label(controller: str) -> str:
    return CONTROLLER_LABELS.get(controller, controller)


def _color(controller: str) -> str | None:
    return _COLORS.get(controller)


def _save(fig: Any, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def _clip_diverged(run: Mapping[str, Any], key: str) -> np.ndarray:
    """The series ``run[key]`` with non-finite samples (after a divergence) left out as NaN."""
    data = np.asarray(run[key], dtype=float)
    return np.where(np.isfinite(data), data, np.nan)


def _plane_limits(reference: np.ndarray, margin: float = 0.35) -> tuple[tuple[float, float], ...]:
    """Axis limits around the reference path, so that a diverged run does not squash it."""
    lo = np.nanmin(reference[:, :2], axis=0)
    hi = np.nanmax(reference[:, :2], axis=0)
    span = np.maximum(hi - lo, 1e-3)
    return (
        (lo[0] - margin * span[0], hi[0] + margin * span[0]),
        (lo[1] - margin * span[1], hi[1] + margin * span[1]),
    )


def _plot_commands(ax: Any, t: np.ndarray, cmd: np.ndarray, title: str) -> None:
    """V_x, V_y on the left axis (m/s), W on a right axis (rad/s)."""
    ax.plot(t, cmd[:, 0], color="tab:blue", label="V_x [m/s]")
    ax.plot(t, cmd[:, 1], color="tab:orange", label="V_y [m/s]")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("linear velocity V_x, V_y [m/s]")
    ax2 = ax.twinx()
    ax2.plot(t, cmd[:, 2], color="tab:green", alpha=0.6, linewidth=0.9, label="W [rad/s]")
    ax2.set_ylabel("angular velocity W [rad/s]")
    ax2.grid(False)
    ax.set_title(title + " (saturated command)")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper right")


def _robust_limits(t: np.ndarray, data: np.ndarray) -> tuple[float, float] | None:
    """y-limits that ignore the first 10 % of the run (at most 5 s: the observer's initial
    transient), or None when there is nothing after it."""
    if len(t) < 10:
        return None
    later = data[t >= t[0] + min(5.0, 0.1 * (t[-1] - t[0]))]
    later = later[np.isfinite(later)]
    if not later.size:
        return None
    lo, hi = float(later.min()), float(later.max())
    pad = max(0.1 * (hi - lo), 1e-4)
    return lo - pad, hi + pad


def plot_run(
    run: Mapping[str, Any],
    path: str | os.PathLike[str],
    title: str = "",
    estimate: str = "ρ̂0",
) -> Path:
    """One run: plane trajectory, pose errors, commands and disturbance estimates (2×2).

    ``estimate`` names what ``run["disturbance_estimate"]`` holds (the ESO's ρ̂0 for
    ``simulate``; a board reports its prediction F̂(t+τ)). The disturbance panel is scaled to
    the run after the observer's initial transient (its peak is left off the axis)."""
    with plt.rc_context(_STYLE):
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        t = np.asarray(run["t"])
        ref = _clip_diverged(run, "reference")
        pose = _clip_diverged(run, "pose")
        ax = axes[0, 0]
        ax.plot(ref[:, 0], ref[:, 1], "--", color="black", label="reference ξ*")
        ax.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="robot ξ")
        ax.plot(pose[0, 0], pose[0, 1], "o", color="tab:blue", label="start")
        (xl, yl) = _plane_limits(ref)
        ax.set_xlim(*xl)
        ax.set_ylim(*yl)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title("trajectory in the plane")
        ax.legend(loc="best")

        err = _clip_diverged(run, "error")
        ax = axes[0, 1]
        ax.plot(t, err[:, 0], label="e_x [m]")
        ax.plot(t, err[:, 1], label="e_y [m]")
        ax2 = ax.twinx()
        ax2.plot(t, err[:, 2], color="tab:green", label="e_ψ [rad]")
        ax2.set_ylabel("orientation error e_ψ [rad]")
        ax2.grid(False)
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("position error [m]")
        ax.set_title("tracking error ξ − ξ*")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="best")

        _plot_commands(axes[1, 0], t, _clip_diverged(run, "command"), "commands in the body frame")

        ax = axes[1, 1]
        if "disturbance" in run:
            dist = _clip_diverged(run, "disturbance")
            for j, name in enumerate(("x", "y", "ψ")):
                ax.plot(t, dist[:, j], "--", color=f"C{j}", alpha=0.6, label=f"F_{name} (true)")
        est = _clip_diverged(run, "disturbance_estimate")
        for j, name in enumerate(("x", "y", "ψ")):
            ax.plot(t, est[:, j], color=f"C{j}", label=f"{estimate} {name} (estimate)")
        shown = [est] + ([_clip_diverged(run, "disturbance")] if "disturbance" in run else [])
        limits = _robust_limits(t, np.concatenate(shown, axis=1)) if len(t) else None
        title_text = "disturbance and its estimate"
        if limits is not None:
            ax.set_ylim(*limits)
            title_text += " (initial transient off scale)"
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("disturbance [m/s, rad/s]")
        ax.set_title(title_text)
        ax.legend(loc="best", ncol=2)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        return _save(fig, path)


def plot_plane_comparison(
    runs: Mapping[str, Mapping[str, Any]],
    path: str | os.PathLike[str],
    title: str = "",
    labels: Mapping[str, str] | None = None,
    styles: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path:
    """Plane trajectories of several runs on one scenario, with the reference (Fig. 3/4), and
    their position errors against time (log scale).

    ``runs`` maps a key (a controller name, or any name given a label in ``labels``) to its
    run result; ``styles`` gives matplotlib line options per key (default: the controller's
    colour). A diverged run is marked with × where it stopped, in both panels.
    """
    labels = labels or {}
    styles = styles or {}
    with plt.rc_context(_STYLE):
        fig, (ax, axe) = plt.subplots(1, 2, figsize=(13, 5.4), width_ratios=(1.1, 1))
        first = next(iter(runs.values()))
        ref = _clip_diverged(first, "reference")
        ax.plot(ref[:, 0], ref[:, 1], "--", color="black", label="reference ξ*", zorder=5)
        (xl, yl) = _plane_limits(ref)
        for name, run in runs.items():
            pose = _clip_diverged(run, "pose")
            style = {"color": _color(name), **styles.get(name, {})}
            label = labels.get(name, _label(name))
            m = run["metrics"]
            t = np.asarray(run["t"])
            err = _clip_diverged(run, "error")
            distance = np.hypot(err[:, 0], err[:, 1]) + 1e-9
            if m["diverged"]:
                label += f" — diverged at t = {m['divergence_time']:.1f} s"
            (line,) = ax.plot(pose[:, 0], pose[:, 1], label=label, **style)
            axe.semilogy(t, distance, label=label, **style)
            if m["diverged"] and len(t):
                end = pose[-1]
                x = float(np.clip(end[0], *xl))
                y = float(np.clip(end[1], *yl))
                ax.plot(x, y, "x", color=line.get_color(), markersize=10, mew=2)
                axe.plot(t[-1], distance[-1], "x", color=line.get_color(), markersize=10, mew=2)
        ax.set_xlim(*xl)
        ax.set_ylim(*yl)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title("trajectory in the plane")
        axe.set_xlabel("time t [s]")
        axe.set_ylabel("position error ‖(e_x, e_y)‖ [m]")
        stopped = any(r["metrics"]["diverged"] for r in runs.values())
        axe.set_title(
            "position error (log scale" + ("; × = diverged, run stopped)" if stopped else ")")
        )
        handles, texts = ax.get_legend_handles_labels()
        fig.legend(
            handles, texts, loc="lower center", ncol=min(2, len(texts)), fontsize=8,
            frameon=False, bbox_to_anchor=(0.5, 0.0),
        )
        if title:
            fig.suptitle(title)
        fig.tight_layout(rect=(0, 0.02 + 0.03 * ((len(texts) + 1) // 2), 1, 1))
        return _save(fig, path)


def plot_experiment(
    run: Mapping[str, Any], path: str | os.PathLike[str], title: str = ""
) -> Path:
    """The paper's experiment figure for one delay: trajectory, body velocities, position and
    orientation errors (2×2)."""
    with plt.rc_context(_STYLE):
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        t = np.asarray(run["t"])
        ref = _clip_diverged(run, "reference")
        pose = _clip_diverged(run, "pose")
        ax = axes[0, 0]
        ax.plot(ref[:, 0], ref[:, 1], "--", color="black", label="reference ξ*")
        ax.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="robot ξ")
        ax.plot(pose[0, 0], pose[0, 1], "o", color="tab:blue", label="start")
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title("trajectory")
        ax.legend(loc="best")

        _plot_commands(axes[0, 1], t, _clip_diverged(run, "command"), "body velocities U(t)")

        err = _clip_diverged(run, "error")
        ax = axes[1, 0]
        ax.plot(t, err[:, 0], label="e_x")
        ax.plot(t, err[:, 1], label="e_y")
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("position error [m]")
        ax.set_title("position errors x − x*, y − y*")
        ax.legend(loc="best")

        ax = axes[1, 1]
        ax.plot(t, err[:, 2], color="tab:green", label="e_ψ")
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("orientation error [rad]")
        ax.set_title("orientation error ψ − ψ*")
        ax.legend(loc="best")
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        return _save(fig, path)


def plot_sweep(
    rows: Sequence[Mapping[str, Any]],
    path: str | os.PathLike[str],
    x: str = "tau",
    metric: str = "rmse_x",
    group: Sequence[str] = ("controller",),
    title: str = "",
) -> Path:
    """A metric against a swept parameter, one line per group (e.g. controller, order).

    ``rows`` are flat dicts (one per run, as written to the sweep CSV); diverged runs are drawn
    as crosses at the top of the axis.
    """
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[g] for g in group), []).append(row)
    with plt.rc_context(_STYLE):
        fig, ax = plt.subplots(figsize=(8, 5))
        finite = [
            float(r[metric]) for r in rows if not r["diverged"] and np.isfinite(float(r[metric]))
        ]
        top = max(finite) * 3 if finite else 1.0
        order = list(CONTROLLER_LABELS)

        def rank(kv: tuple[tuple[Any, ...], Any]) -> tuple[int, str]:
            head = str(kv[0][0])
            return (order.index(head) if head in order else len(order), str(kv[0]))

        for key, members in sorted(groups.items(), key=rank):
            members = sorted(members, key=lambda r: float(r[x]))
            xs = np.array([float(r[x]) for r in members])
            ys = np.array(
                [np.nan if r["diverged"] else float(r[metric]) for r in members], dtype=float
            )
            name = ", ".join(
                _label(str(k)) if g == "controller" else f"{g}={k}"
                for g, k in zip(group, key, strict=True)
            )
            color = _color(str(key[0])) if group[0] == "controller" and len(groups) <= 4 else None
            (line,) = ax.semilogy(xs, ys, "o-", color=color, label=name, markersize=3)
            div = np.array([bool(r["diverged"]) for r in members])
            if div.any():
                ax.plot(xs[div], np.full(div.sum(), top), "x", color=line.get_color())
        ax.set_xlabel(_AXIS_LABELS.get(x, x))
        ax.set_ylabel(_AXIS_LABELS.get(metric, metric))
        ax.set_title(title or f"{metric} against {x} (× = diverged)")
        ax.legend(loc="best", fontsize=7)
        fig.tight_layout()
        return _save(fig, path)


_AXIS_LABELS = {
    "tau": "input delay τ [s]",
    "plant_ratio": "plant delay / controller delay τ_plant / τ",
    "order": "extended states p",
    "k": "tracking gain K [1/s]",
    "rmse_x": "RMSE x [m]",
    "rmse_y": "RMSE y [m]",
    "rmse_psi": "RMSE ψ [rad]",
    "rmse_steady_x": "steady RMSE x (second half) [m]",
    "rmse_steady_y": "steady RMSE y (second half) [m]",
    "rmse_steady_psi": "steady RMSE ψ (second half) [rad]",
    "iae_x": "IAE x [m·s]",
    "iae_y": "IAE y [m·s]",
    "iae_psi": "IAE ψ [rad·s]",
    "peak_x": "peak |e_x| [m]",
    "peak_y": "peak |e_y| [m]",
    "peak_psi": "peak |e_ψ| [rad]",
}
