"""The paper's experiments, one module each, run by ``sphnn reproduce``.

Each writes ``OUT/NAME/{config.json, metrics.json, figures/*.png, report.md}``
and ``OUT/index.html`` covers every experiment in ``OUT``.
"""

from __future__ import annotations

import functools
import importlib
import time
from pathlib import Path

from ..outputs import check_output_dir, staged_dir
from .base import Claim, Context, Result
from .report import write_experiment, write_index
from .settings import Settings

EXPERIMENTS: dict[str, str] = {
    "mass-spring": "mass_spring",
    "undamped": "undamped",
    "arm": "arm",
    "duffing": "duffing",
    "passivity": "passivity",
    "agents": "agents",
    "control": "control",
    "compositional": "compositional",
}


def resolve(name: str) -> list[str]:
    if name == "all":
        return list(EXPERIMENTS)
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; expected 'all' or one of "
                         f"{list(EXPERIMENTS)}")
    return [name]


def settings_class(name: str):
    """The experiment's declared settings (a frozen [`Settings`][sphnn.experiments.Settings]
    dataclass), or ``None`` for one still on the ``ctx.setting(...)`` path."""
    module = importlib.import_module(f".{EXPERIMENTS[name]}", __name__)
    return getattr(module, "SETTINGS", None)


def settings(name: str, profile: str = "quick", overrides: dict | None = None):
    """Experiment ``name``'s settings for ``profile`` with ``overrides``
    applied (unknown keys and values of the wrong type refused by name)."""
    cls = settings_class(name)
    if cls is None:
        raise ValueError(f"experiment {name!r} declares no settings dataclass yet")
    return cls.profile(profile).override(overrides)


def known_settings(name: str) -> set[str]:
    """The settings ``--set`` may override: the fields of the experiment's
    settings dataclass (or, on the compatibility path, the names it reads with
    ``ctx.setting(...)``)."""
    import inspect
    import re

    cls = settings_class(name)
    if cls is not None:
        return set(cls.names())
    module = importlib.import_module(f".{EXPERIMENTS[name]}", __name__)
    return set(re.findall(r'setting\(\s*"(\w+)"', inspect.getsource(module)))


def reproduce(name: str, out: str | Path = "runs", *, quick: bool = True, force: bool = False,
              seed: int = 0, overrides: dict | None = None, progress: bool = False,
              log=print, backend: str = "serial") -> Path:
    """Run experiment ``name`` (or ``"all"``) into ``out``; returns ``out/index.html``.

    An existing ``out/NAME`` is never replaced unless ``force=True``: the check
    is made for every requested experiment before any of them runs.
    ``backend="ray"`` (or ``"auto"``) runs the experiments as parallel Ray jobs
    ([`sphnn.fanout.map_jobs`][sphnn.fanout.map_jobs]); the metrics are the same as serially."""
    names = resolve(name)
    out = Path(out)
    existing = [n for n in names if (out / n).exists()]
    if existing and not force:
        raise FileExistsError(
            f"{', '.join(str(out / n) for n in existing)} already exist(s); "
            "pass --force to replace, or choose another --out"
        )
    unknown = sorted(set(overrides or {}) - set().union(*(known_settings(n) for n in names)))
    if unknown:
        raise ValueError(f"--set: unknown setting(s) {unknown} for {', '.join(names)}; expected "
                         f"some of {sorted(set().union(*(known_settings(n) for n in names)))}")
    profile = "quick" if quick else "full"
    for n in names:  # convert and check every value before any experiment runs
        cls = settings_class(n)
        if cls is not None:
            cls.profile(profile).override(overrides, strict=False)
    known = ("config.json", "metrics.json", "report.md", "figures")
    for n in names:  # refuse a folder that cannot be replaced before any experiment runs
        check_output_dir(out / n, force=force, known=known)
    job = functools.partial(_run_one, out=out, force=force, known=known, profile=profile,
                            seed=seed, overrides=dict(overrides or {}), progress=progress)
    if backend != "serial" and len(names) > 1:
        from ..fanout import map_jobs

        lines = map_jobs(job, names, backend=backend)
    else:
        lines = []
        for n in names:
            lines.append(job(n))
            log(lines[-1])
    if backend != "serial" and len(names) > 1:
        for line in lines:
            log(line)
    return write_index(out)


def _run_one(n, *, out, force, known, profile, seed, overrides, progress) -> str:
    # built in a temporary sibling, swapped in only on success (sphnn.outputs)
    with staged_dir(out / n, force=force, known=known,
                    command=f"sphnn reproduce {n}") as folder:
        cls = settings_class(n)
        declared = None if cls is None else cls.profile(profile).override(overrides,
                                                                          strict=False)
        ctx = Context(name=n, out=folder, profile=profile, seed=seed,
                      overrides=dict(overrides), progress=progress, settings=declared)
        module = importlib.import_module(f".{EXPERIMENTS[n]}", __name__)
        start = time.perf_counter()
        result = module.run(ctx)
        result.config = {"experiment": n, "profile": profile, "seed": seed,
                         "overrides": dict(overrides), **result.config}
        if declared is not None:
            result.config["settings"] = declared.as_dict()
        result.metrics["wall_time_s"] = round(time.perf_counter() - start, 2)
        write_experiment(n, folder, result)
    folder = out / n
    held = sum(c.holds is True for c in result.claims)
    return (f"{n}: {held}/{len(result.claims)} claims held, "
            f"{result.metrics['wall_time_s']:.0f} s → {folder / 'report.md'}")


__all__ = ["EXPERIMENTS", "Claim", "Context", "Result", "Settings", "reproduce", "resolve",
           "settings", "settings_class"]
