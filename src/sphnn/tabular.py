"""Paths as a CSV table: what [`sphnn.Trajectory.to_csv`][sphnn.Trajectory.to_csv] and
``sphnn simulate --out paths.csv`` write, and what ``sphnn train --data`` and
[`sphnn.nn.load_trajectories`][sphnn.nn.load_trajectories] read back.

One row per path and saved time: ``trajectory, t``, the states (``q, p`` for
one degree of freedom; ``q1..qd, p1..pd`` for an even dimension; ``x1..xn``
otherwise; or the names given), then the inputs ``u`` / ``u1..um`` when the
paths carry a non-zero input (an unforced system gets no input columns).
"""

from __future__ import annotations

import csv
import os
import tempfile
from pathlib import Path

import numpy as np

from .filemodes import honour_umask


def state_names(n: int) -> list[str]:
    """Default column names of ``n`` states: ``q, p``; ``q1..qd, p1..pd``; ``x1..xn``."""
    if n == 2:
        return ["q", "p"]
    if n % 2 == 0:
        d = n // 2
        return [f"q{i + 1}" for i in range(d)] + [f"p{i + 1}" for i in range(d)]
    return [f"x{i + 1}" for i in range(n)]


def input_names(m: int) -> list[str]:
    """Default column names of ``m`` inputs: ``u`` or ``u1..um``."""
    return ["u"] if m == 1 else [f"u{i + 1}" for i in range(m)]


def trajectory_to_csv(traj, path: str | os.PathLike, *, overwrite: bool = False,
                      states: list[str] | None = None, inputs: bool = True) -> Path:
    """Write ``traj`` (``t (T,)``, ``x (P, T, n)``, optional ``u (P, T, m)``) as a
    CSV table (see the module docstring). Refuses to replace a file unless
    ``overwrite``; written to a temporary file and renamed, mode per the umask."""
    path = Path(path)
    if path.suffix != ".csv":
        raise ValueError(f"path must end in .csv, got {str(path)!r}")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (CLI: --force) to replace it")
    t = np.asarray(traj.t)
    x = np.asarray(traj.x)
    P, T, n = x.shape
    names = state_names(n) if states is None else list(states)
    if len(names) != n or len(set(names)) != n:
        raise ValueError(f"states must be {n} distinct column names, got {names}")
    u = None if (traj.u is None or not inputs) else np.asarray(traj.u)
    if u is not None and (u.shape[-1] == 0 or not np.any(u)):
        u = None  # an unforced system: no input columns
    header = ["trajectory", "t", *names, *([] if u is None else input_names(u.shape[-1]))]
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.partial-", dir=path.parent)
    honour_umask(tmp)  # mkstemp makes 0600
    try:
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for i in range(P):
                block = [np.full(T, i), t, *x[i].T, *([] if u is None else u[i].T)]
                for row in zip(*block, strict=True):
                    w.writerow([int(row[0]), *(str(v) for v in row[1:])])  # dtype's digits
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


__all__ = ["input_names", "state_names", "trajectory_to_csv"]
