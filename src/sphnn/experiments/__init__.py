"""The paper's experiments (SPEC §6), one module each, run by ``sphnn reproduce``.

Each writes ``OUT/NAME/{config.json, metrics.json, figures/*.png, report.md}``
and ``OUT/index.html`` covers every experiment in ``OUT``.
"""

from __future__ import annotations

import importlib
import shutil
import time
from pathlib import Path

from .base import Claim, Context, Result
from .report import write_experiment, write_index

EXPERIMENTS: dict[str, str] = {
    "mass-spring": "mass_spring",
    "undamped": "undamped",
    "arm": "arm",
    "duffing": "duffing",
    "passivity": "passivity",
    "agents": "agents",
}


def resolve(name: str) -> list[str]:
    if name == "all":
        return list(EXPERIMENTS)
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; expected 'all' or one of "
                         f"{list(EXPERIMENTS)}")
    return [name]


def reproduce(name: str, out: str | Path = "runs", *, quick: bool = True, force: bool = False,
              seed: int = 0, overrides: dict | None = None, progress: bool = False,
              log=print) -> Path:
    """Run experiment ``name`` (or ``"all"``) into ``out``; returns ``out/index.html``.

    An existing ``out/NAME`` is never replaced unless ``force=True``: the check
    is made for every requested experiment before any of them runs."""
    names = resolve(name)
    out = Path(out)
    existing = [n for n in names if (out / n).exists()]
    if existing and not force:
        raise FileExistsError(
            f"{', '.join(str(out / n) for n in existing)} already exist(s); "
            "pass --force to replace, or choose another --out"
        )
    profile = "quick" if quick else "full"
    for n in names:
        folder = out / n
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        ctx = Context(name=n, out=folder, profile=profile, seed=seed,
                      overrides=dict(overrides or {}), progress=progress)
        module = importlib.import_module(f".{EXPERIMENTS[n]}", __name__)
        start = time.perf_counter()
        result = module.run(ctx)
        result.config = {"experiment": n, "profile": profile, "seed": seed,
                         "overrides": dict(overrides or {}), **result.config}
        result.metrics["wall_time_s"] = round(time.perf_counter() - start, 2)
        write_experiment(n, folder, result)
        held = sum(c.holds is True for c in result.claims)
        log(f"{n}: {held}/{len(result.claims)} claims held, "
            f"{result.metrics['wall_time_s']:.0f} s → {folder / 'report.md'}")
    return write_index(out)


__all__ = ["EXPERIMENTS", "Claim", "Context", "Result", "reproduce", "resolve"]
