"""Figures of controlled runs: ``E V(X_t)`` with bands under its bound, sample paths,
success rate against the noise level, tuning histories (Agg backend, tight bbox)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

STATE_LABELS = {"ball_and_beam": ("r [m]", "θ [rad]", "p_r", "p_θ")}


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


def _lyapunov_axes(ax, series, label, color):
    t = np.asarray(series["t"])
    ax.plot(t, series["mean"], color=color, label=f"{label}: E V(X_t)")
    mean = np.asarray(series["mean"])
    # a lower band edge ≤ 0 cannot be drawn on a log axis: clip it for display only
    ax.fill_between(t, np.maximum(series["lo"], 0.05 * mean), series["hi"], color=color,
                    alpha=0.2)
    ax.plot(t, series["bound"], color=color, ls="--", lw=1,
            label=f"{label}: e^(−ct)E V₀ + d/c")


def expected_V(path, t_series: dict, *, title: str) -> Path:
    """One panel per entry ``{panel title: {controller: report.series}}``."""
    panels = list(t_series)
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.4), squeeze=False,
                             constrained_layout=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, panel in zip(axes[0], panels, strict=True):
        for i, (label, series) in enumerate(t_series[panel].items()):
            _lyapunov_axes(ax, series, label, colors[i % len(colors)])
        ax.set_yscale("log")
        ax.set_xlabel("time t")
        ax.set_title(panel, fontsize=9)
    axes[0, 0].set_ylabel("E V(X_t) (each controller its own V)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=4,
               fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def sample_paths(path, t, paths: dict, *, coords=(0, 1), labels=("r [m]", "θ [rad]"),
                 n_show: int = 12, title: str) -> Path:
    """Rows: coordinates; columns: ``paths[name] = x (P, T, n)``."""
    names = list(paths)
    fig, axes = plt.subplots(len(coords), len(names), figsize=(3.8 * len(names), 5.2),
                             squeeze=False, sharex=True, constrained_layout=True)
    t = np.asarray(t)
    for j, name in enumerate(names):
        x = np.asarray(paths[name])
        for i, c in enumerate(coords):
            ax = axes[i, j]
            for k in range(min(n_show, x.shape[0])):
                ax.plot(t, x[k, :, c], lw=0.7, alpha=0.7)
            ax.axhline(0, color="k", lw=0.6)
            if i == 0:
                ax.set_title(name, fontsize=9)
            if j == 0:
                ax.set_ylabel(labels[i])
            if i == len(coords) - 1:
                ax.set_xlabel("time t")
    fig.suptitle(title)
    return _save(fig, path)


def success_vs_sigma(path, sigmas, rates: dict, *, threshold: float = 0.95,
                     title: str, intervals: dict | None = None) -> Path:
    """``rates[label]`` per σ; ``intervals[label]`` (optional): ``(lo, hi)`` per σ, drawn
    as error bars (e.g. Wilson 95 % intervals)."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0), constrained_layout=True)
    styles = [("o", "-", 9), ("s", "--", 7), ("^", "-.", 7), ("x", ":", 9), ("D", "-", 5)]
    for i, (label, values) in enumerate(rates.items()):
        marker, ls, ms = styles[i % len(styles)]
        yerr = None
        if intervals and label in intervals:
            lo, hi = np.asarray(intervals[label], float).T
            yerr = np.stack([np.asarray(values) - lo, hi - np.asarray(values)])
        ax.errorbar(sigmas, values, yerr=yerr, marker=marker, ls=ls, ms=ms, mfc="none",
                    mew=1.5, capsize=3, label=label)
    ax.axhline(threshold, color="0.3", ls="--", lw=1, label=f"{threshold:.0%}")
    if intervals:
        ax.plot([], [], " ", label="bars: 95 % intervals (Wilson)")
    ax.set_xlabel("noise level σ (torque and ball momentum)")
    ax.set_ylabel("success rate (in the target set at t1)")
    low = min(min(v) for v in rates.values())
    ax.set_ylim(max(0.0, min(low, threshold) - 0.05), 1.02)
    ax.set_title(title)
    ax.legend(loc="lower left", fontsize=8)
    return _save(fig, path)


def tuning_history(path, histories: dict, *, title: str) -> Path:
    """``histories[label] = {"wall_s": [...], "best": [...]}``: fitness vs wall time."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0), constrained_layout=True)
    for label, h in histories.items():
        ax.plot(h["wall_s"], h["best"], "o-", ms=3, label=label)
    ax.set_xlabel("wall time [s] (compilation included)")
    ax.set_ylabel("best fitness (expected cost)")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def curve(path, x, ys: dict, *, xlabel: str, ylabel: str, title: str, logy=False,
          hlines: dict | None = None, bands: dict | None = None) -> Path:
    fig, ax = plt.subplots(figsize=(6.0, 4.0), constrained_layout=True)
    for label, y in ys.items():
        xs, y = (x, y) if not isinstance(y, tuple) else y
        (line,) = ax.plot(xs, y, label=label)
        if bands and label in bands:
            ax.fill_between(xs, *bands[label], color=line.get_color(), alpha=0.25)
    for i, (label, v) in enumerate((hlines or {}).items()):
        ax.axhline(v, color=("0.3", "tab:red", "tab:green")[i % 3], ls=("--", ":", "-.")[i % 3],
                   lw=1.2, label=label)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def single_run(folder, sol, report, *, name: str, kind: str) -> list[Path]:
    """The figures of one ``sphnn control`` run."""
    folder = Path(folder)
    figs = [expected_V(folder / "expected_V.png", {f"{name}, {kind}": {kind: report.series}},
                       title="E V(X_t) (±band) under the fitted bound")]
    labels = STATE_LABELS.get(name, ("q", "p"))
    figs.append(sample_paths(folder / "sample_paths.png", sol.t, {kind: sol.x},
                             labels=labels[:2], title=f"{name}: sample paths"))
    u = np.asarray(sol.u)
    figs.append(curve(folder / "control.png", np.asarray(sol.t),
                      {f"path {k}": u[k, :, 0] for k in range(min(5, u.shape[0]))},
                      xlabel="time t", ylabel="u", title=f"{kind}: control input"))
    return figs
