"""Matplotlib figures of paths, energies, passivity and learned models.

Every function writes a PNG (Agg backend: files, no screen; tight bounding
box) and returns its path. What a newcomer reaches for first:

- [`phase_portrait`][sphnn.plots.phase_portrait] ``(traj, path)``: sample paths and the mean path in
  two coordinates; ``phase_portrait(traj.part("pend1"), ...)`` is titled with
  the part's name;
- [`ledger_plot`][sphnn.plots.ledger_plot] ``(ledger, path)``: the energy ledger of
  [`sphnn.energy_ledger`][sphnn.energy_ledger], each cumulative term's mean over paths
  (stored = dissipated + supplied + injected + martingale + residual);
- [`passivity_bands`][sphnn.plots.passivity_bands] ``(report, path)``: a
  [`sphnn.PassivityReport`][sphnn.PassivityReport]'s ``series``: the expected excess of stored
  over supplied energy with its confidence band and the numerical allowance
  (weak, discrete), or the per-path excess (strong);
- [`learned_vs_true`][sphnn.plots.learned_vs_true] ``(t, true, learned, path)``: each state
  component of two sets of paths over time, mean ± 2 standard deviations (a learned
  model against the truth or the data);
- [`energy_vs_time`][sphnn.plots.energy_vs_time], [`states_vs_time`][sphnn.plots.states_vs_time],
  [`curves_vs_time`][sphnn.plots.curves_vs_time], [`training_curves`][sphnn.plots.training_curves] /
  [`loss_curves`][sphnn.plots.loss_curves] (a [`sphnn.nn.fit`][sphnn.nn.fit] history),
  [`sigma_comparison`][sphnn.plots.sigma_comparison],
  [`covariance_comparison`][sphnn.plots.covariance_comparison],
  [`poincare_sections`][sphnn.plots.poincare_sections], [`bars`][sphnn.plots.bars].
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def phase_portrait(traj, path, *, n_show: int = 20, mean: bool = True, coords=(0, 1),
                   labels=("q", "p"), title: str | None = None) -> Path:
    """Phase portrait of up to ``n_show`` paths (and the mean path) in two coordinates."""
    x = np.asarray(traj.x)
    i, j = coords
    fig, ax = plt.subplots(figsize=(5.2, 4.6), constrained_layout=True)
    for k in range(min(n_show, x.shape[0])):
        ax.plot(x[k, :, i], x[k, :, j], lw=0.6, alpha=0.5, color="tab:blue",
                label="sample paths" if k == 0 else None)
    if mean:
        ax.plot(x[:, :, i].mean(0), x[:, :, j].mean(0), lw=2, color="k", label="mean path")
    ax.plot(x[0, 0, i], x[0, 0, j], "o", color="tab:red", label="start")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(title or f"{_name(traj.meta)}: phase portrait")
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def _name(meta: dict) -> str:
    """What a trajectory shows: the part of an interconnection, or the system."""
    meta = meta or {}
    if meta.get("part"):
        whole = meta.get("part_of")
        return f"{meta['part']}" + (f" (part of {whole})" if whole else "")
    return str(meta.get("system") or "system")


def ledger_plot(ledger, path, *, title: str | None = None, terms=None) -> Path:
    """The energy ledger's cumulative terms (mean over paths) against time:
    ``stored = dissipated + supplied + injected + martingale + residual``
    ([`sphnn.energy_ledger`][sphnn.energy_ledger]); ``terms`` selects some of them."""
    t = np.asarray(ledger.t)
    terms = terms or ledger.TERMS
    styles = {"stored": dict(color="k", lw=2.0), "residual": dict(color="0.5", ls=":")}
    fig, ax = plt.subplots(figsize=(6.6, 4.3), constrained_layout=True)
    ax.axhline(0.0, color="0.6", lw=0.7)
    for k in terms:
        ax.plot(t, np.asarray(getattr(ledger, k)).mean(0), label=k, **styles.get(k, {}))
    ax.set_xlabel("time t")
    ax.set_ylabel("cumulative energy (mean over paths)")
    ax.set_title(title or f"energy ledger ({ledger.method}): stored = dissipated + supplied + "
                 "injected + martingale + residual", fontsize=9)
    _legend(fig, ax, many=6)
    return _save(fig, path)


def passivity_bands(report, path, *, title: str | None = None) -> Path:
    """A passivity report's ``series`` against time.

    Weak / discrete: the expected excess ``E[ΔH − supply]`` (per step for
    discrete) with its confidence band and the numerical allowance, the
    region above the allowance shaded: passivity holds where the band stays
    below it. Strong: the excess of every path (10th–90th percentile band, the
    median and the worst path)."""
    series = report.series or {}
    t = np.asarray(series["t"], float)
    fig, ax = plt.subplots(figsize=(6.6, 4.3), constrained_layout=True)
    ax.axhline(0.0, color="0.5", lw=0.8, ls="--")
    if "mean" in series:
        mean, lo, hi = (np.asarray(series[k], float) for k in ("mean", "lo", "hi"))
        allow = np.asarray(series["allowance"], float)
        n = min(len(t), len(mean))
        t, mean, lo, hi, allow = t[:n], mean[:n], lo[:n], hi[:n], allow[:n]
        pct = f"{100 * report.confidence:g} %"
        what = "E[ΔH^k − h yᵀu] per step" if report.kind == "discrete" else "E[ΔH − supply]"
        ax.fill_between(t, lo, hi, color="tab:blue", alpha=0.25, label=f"{pct} band")
        ax.plot(t, mean, color="tab:blue", lw=1.5, label=f"expected excess {what}")
        ax.plot(t, allow, color="tab:red", lw=1.0, ls=":", label="numerical allowance")
        ax.set_ylabel("energy excess (stored − supplied)")
    else:
        excess = np.asarray(series["excess"], float)
        q10, q50, q90 = np.percentile(excess, [10, 50, 90], axis=0)
        worst = excess[int(np.argmax(excess.max(axis=1)))]
        ax.fill_between(t, q10, q90, color="tab:blue", alpha=0.25, label="10–90 % of paths")
        ax.plot(t, q50, color="tab:blue", lw=1.5, label="median path")
        ax.plot(t, worst, color="tab:red", lw=1.0, label="worst path")
        ax.set_ylabel("H(X_t) − H(X_0) − supplied, per path")
    verdict = {True: "holds", False: "fails", None: "inconclusive"}[report.holds]
    ax.set_xlabel("time t")
    ax.set_title(title or f"{report.kind} passivity: {verdict}")
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def learned_vs_true(t, true, learned, path, *, labels=None, names=("true", "learned"),
                    title: str = "learned model vs truth") -> Path:
    """Each state component over time for two sets of paths ``(P, T, n)`` (or
    one path ``(T, n)``): the mean and a ±2 standard deviation band over paths,
    e.g. paths of the true system and of a learned model from the same
    initial state."""
    t = np.asarray(t, float)
    a, b = (np.asarray(v, float) for v in (true, learned))
    a, b = (v[None] if v.ndim == 2 else v for v in (a, b))
    n = a.shape[-1]
    labels = labels or (["q", "p"] if n == 2 else [f"x{i + 1}" for i in range(n)])
    fig, axes = plt.subplots(n, 1, figsize=(7.0, 2.3 * n + 0.8), sharex=True,
                             layout="constrained")
    axes = np.atleast_1d(axes)
    for j, ax in enumerate(axes):
        for x, name, color, ls in ((a, names[0], "k", "-"), (b, names[1], "tab:orange", "--")):
            m, s = x[..., j].mean(0), x[..., j].std(0)
            ax.plot(t, m, color=color, ls=ls, lw=1.4, label=f"{name}: mean")
            if x.shape[0] > 1:
                ax.fill_between(t, m - 2 * s, m + 2 * s, color=color, alpha=0.15,
                                label=f"{name}: ±2 sd ({x.shape[0]} paths)")
        ax.set_ylabel(labels[j])
    axes[-1].set_xlabel("time t")
    _legend(fig, axes[0], many=0)
    fig.suptitle(title)
    return _save(fig, path)


def energy_vs_time(t, series: dict, path, *, bands: dict | None = None,
                   ylabel: str = "energy H", title: str = "energy vs time",
                   symlog: float | None = None, zero_line: bool = False) -> Path:
    """Curves ``series[label] = values(t)`` with optional ``bands[label] = (lo, hi)``;
    ``symlog`` sets a symmetric-log y axis with that linear threshold."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    if zero_line:
        ax.axhline(0.0, color="0.4", lw=0.8, ls="--")
    if symlog:
        ax.set_yscale("symlog", linthresh=symlog)
    for label, values in series.items():
        (line,) = ax.plot(t, np.asarray(values), label=label)
        if bands and label in bands:
            lo, hi = bands[label]
            ax.fill_between(t, np.asarray(lo), np.asarray(hi), color=line.get_color(), alpha=0.2)
    ax.set_xlabel("time t")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")  # never clip a long title or an outside legend
    plt.close(fig)
    return path


def paths_vs_time(t, paths, path, *, ylabel: str, title: str, labels=None,
                  styles=None, zero_line: bool = False) -> Path:
    """Several curves over time (``paths`` is ``(k, T)``)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8), constrained_layout=True)
    if zero_line:
        ax.axhline(0.0, color="0.4", lw=0.8, ls="--")
    for k, y in enumerate(np.asarray(paths)):
        label = labels[k] if labels else f"path {k + 1}"
        ax.plot(t, y, lw=1, label=label, **((styles or {}).get(label, {})))
    ax.set_xlabel("time t")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def covariance_comparison(estimated, exact, path, *, title: str) -> Path:
    """Side-by-side heat maps of an estimated and an exact covariance matrix."""
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6), constrained_layout=True)
    vmax = float(np.max(np.abs(exact)))
    for ax, mat, name in zip(axes, (estimated, exact, estimated - exact),
                             ("Monte Carlo", "exact", "difference"), strict=True):
        im = ax.imshow(mat, cmap="RdBu_r", vmin=-vmax, vmax=vmax)
        ax.set_title(name)
        ax.set_xlabel("state index")
        ax.set_ylabel("state index")
    fig.colorbar(im, ax=axes, shrink=0.8, label="covariance")
    fig.suptitle(title)
    return _save(fig, path)


def bars(labels, values, path, *, ylabel: str, title: str) -> Path:
    """A labelled bar chart."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8), constrained_layout=True)
    ax.bar(range(len(values)), values, color="tab:blue")
    ax.set_xticks(range(len(values)), labels, rotation=20, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.set_ylim(0, max(1.0, max(values) * 1.1))
    return _save(fig, path)


def training_curves(histories, path, *, title: str, labels=None) -> Path:
    """Training and validation loss over steps (log scale) of one ``fit`` history
    or several (``histories`` a dict label -> history, or one history)."""
    if "step" in histories:
        histories = {labels or "model": histories}
    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    for label, h in histories.items():
        (line,) = ax.plot(h["step"], h["train_loss"], label=f"{label} (train)")
        val = np.asarray(h.get("val_loss", []), dtype=float)
        if val.size and np.isfinite(val).any():
            ax.plot(h["step"], val, ls="--", color=line.get_color(), label=f"{label} (validation)")
    ax.set_yscale("symlog", linthresh=1e-6) if _has_nonpositive(histories) else ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("loss")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def _has_nonpositive(histories) -> bool:
    values = [np.asarray(h["train_loss"], float) for h in histories.values()]
    return any((v <= 0).any() for v in values if v.size)


# ------------------------------------------- learned models (mass-spring, undamped)
def _legend(fig, ax, many: int = 5, **kw):
    """An in-axes legend for few entries, outside below the axes for many."""
    handles, labels = ax.get_legend_handles_labels()
    if len(labels) <= many:
        ax.legend(loc="best", fontsize=7, **kw)
    else:
        ncol = len(labels) if len(labels) <= 4 else 2 if len(labels) <= 12 else 3
        fig.legend(handles, labels, loc="outside lower center", fontsize=7, ncol=ncol)


def loss_curves(histories: dict, path, *, floors: dict | None = None, styles: dict | None = None,
                title: str = "training curves", ylabel: str = "loss") -> Path:
    """Training (solid) and validation (dashed) loss per model on a log axis;
    ``histories[label]`` has ``step``, ``train_loss``, ``val_loss`` (as
    [`sphnn.nn.fit`][sphnn.nn.fit] returns); ``styles[label]`` may give ``color`` and
    ``marker``; ``floors[text] = value`` draws dotted reference levels."""
    fig, ax = plt.subplots(figsize=(6.6, 4.4 + 0.12 * len(histories)), layout="constrained")
    for label, h in histories.items():
        step = np.asarray(h["step"])
        st = {k: v for k, v in (styles or {}).get(label, {}).items() if k in ("color", "marker")}
        st.setdefault("markevery", max(1, len(step) // 8))
        (line,) = ax.plot(step, np.asarray(h["train_loss"], float), lw=1.5, ms=4,
                          label=f"{label}: train", **st)
        val = np.asarray(h["val_loss"], float)
        if np.isfinite(val).any():
            ax.plot(step, val, lw=1.2, ls="--", ms=4, label=f"{label}: validation",
                    **{**st, "color": line.get_color(), "markerfacecolor": "none"})
    for text, value in (floors or {}).items():
        ax.axhline(value, color="0.35", lw=0.9, ls=":")
        ax.annotate(text, (1.0, value), xycoords=("axes fraction", "data"),
                    xytext=(-4, -3), textcoords="offset points", ha="right", va="top",
                    fontsize=7, color="0.3")
    ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    _legend(fig, ax, many=4)
    return _save(fig, path)


def phase_curves(series: dict, path, *, labels=("q", "p"), styles: dict | None = None,
                 title: str = "phase portrait", equal: bool = True) -> Path:
    """Curves ``series[label] = (T, 2)`` in the plane (truth and models), with
    the common start marked."""
    fig, ax = plt.subplots(figsize=(5.6, 5.0 + 0.1 * len(series)), layout="constrained")
    first = None
    for label, xy in series.items():
        xy = np.asarray(xy)
        first = xy[0] if first is None else first
        ax.plot(xy[:, 0], xy[:, 1], label=label, **{"lw": 1.0, **(styles or {}).get(label, {})})
    if first is not None:
        ax.plot(first[0], first[1], "o", color="tab:red", ms=5, label="start", zorder=5)
    if equal:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(title)
    _legend(fig, ax, many=0)  # long orbits fill the plane: no place inside is free
    return _save(fig, path)


def states_vs_time(t, series: dict, path, *, labels=("q", "p"), styles: dict | None = None,
                   title: str = "states vs time") -> Path:
    """One panel per state component: ``series[label] = (T, n)``."""
    n = len(labels)
    fig, axes = plt.subplots(n, 1, figsize=(7.2, 2.3 * n + 0.6 + 0.1 * len(series)),
                             sharex=True, layout="constrained")
    axes = np.atleast_1d(axes)
    for label, x in series.items():
        x = np.asarray(x)
        for j, ax in enumerate(axes):
            ax.plot(t, x[:, j], label=label, **{"lw": 1.0, **(styles or {}).get(label, {})})
    for j, ax in enumerate(axes):
        ax.set_ylabel(labels[j])
    axes[-1].set_xlabel("time t")
    _legend(fig, axes[0], many=0)  # oscillations fill the panels
    fig.suptitle(title)
    return _save(fig, path)


def curves_vs_time(t, series: dict, path, *, bands: dict | None = None, ylabel: str,
                   title: str, logy: bool = False, styles: dict | None = None,
                   hline: float | None = None, ylim=None) -> Path:
    """Like [`energy_vs_time`][sphnn.plots.energy_vs_time] with per-curve ``styles``, an optional
    log axis, y limits and a dotted reference level ``hline``."""
    fig, ax = plt.subplots(figsize=(6.6, 4.2 + 0.1 * len(series)), layout="constrained")
    if hline is not None:
        ax.axhline(hline, color="0.4", lw=0.8, ls=":")
    for label, values in series.items():
        (line,) = ax.plot(t, np.asarray(values), label=label,
                          **{"lw": 1.2, **(styles or {}).get(label, {})})
        if bands and label in bands:
            lo, hi = bands[label]
            ax.fill_between(t, np.asarray(lo), np.asarray(hi), color=line.get_color(), alpha=0.2)
    if logy:
        ax.set_yscale("log")
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.set_xlabel("time t")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    _legend(fig, ax)
    return _save(fig, path)


def sigma_comparison(components, true, learned: dict, path, *, title: str,
                     ylabel: str = "noise amplitude √(ΣΣᵀ)ᵢᵢ", colors: dict | None = None) -> Path:
    """Grouped bars: for each state component, the noise amplitude of each
    model (the mean over a set of states; the whiskers span the 10th to 90th
    percentiles), with
    the true value as a black line across the group. ``learned[label] = (k, n)``;
    ``colors[label]`` optional."""
    fig, ax = plt.subplots(figsize=(6.6, 4.0), constrained_layout=True)
    n = len(components)
    width = 0.8 / max(1, len(learned))
    pos = np.arange(n)
    for k, (label, vals) in enumerate(learned.items()):
        vals = np.asarray(vals, float)
        mean = vals.mean(0)
        lo, hi = np.percentile(vals, [10, 90], axis=0)
        err = np.clip(np.stack([mean - lo, hi - mean]), 0, None)
        ax.bar(pos - 0.4 + (k + 0.5) * width, mean, width, yerr=err, capsize=3, label=label,
               color=(colors or {}).get(label), ecolor="0.3")
    true = np.asarray(true, float)
    ax.hlines(true, pos - 0.45, pos + 0.45, colors="k", lw=2.5, label="true", zorder=5)
    for x, v in zip(pos, true, strict=True):
        ax.annotate(f"true {v:g}", (x, v), xytext=(0, 4), textcoords="offset points",
                    ha="center", fontsize=7)
    top = ax.get_ylim()[1]
    ax.set_ylim(-0.03 * top, top)
    ax.set_xticks(pos, components)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="best", fontsize=7)
    return _save(fig, path)


# ------------------------------------------------------- arm and Duffing experiments
def poincare_sections(sections: dict, path, *, labels=("q", "p"), title: str,
                      colors: dict | None = None, marker_size: float = 1.0) -> Path:
    """Side-by-side scatter plots of Poincaré sections on common axes:
    ``sections[label] = (k, 2)`` points ``(q, p)`` at the strobe times."""
    n = max(1, len(sections))
    fig, axes = plt.subplots(1, n, figsize=(4.4 * n + 0.4, 4.4), sharex=True, sharey=True,
                             constrained_layout=True)
    axes = np.atleast_1d(axes)
    for ax, (label, pts) in zip(axes, sections.items(), strict=False):
        pts = np.asarray(pts, float).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        ax.scatter(pts[:, 0], pts[:, 1], s=marker_size, lw=0, alpha=0.6,
                   color=(colors or {}).get(label, "k"), label=f"{label} ({len(pts)} points)")
        ax.set_xlabel(labels[0])
        ax.set_title(label)
        ax.legend(loc="upper right", fontsize=7, markerscale=6)
    axes[0].set_ylabel(labels[1])
    fig.suptitle(title)
    return _save(fig, path)
