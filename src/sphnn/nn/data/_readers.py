"""Readers of users' trajectory files (``.npz``, CSV): the CSV layout, the
checks that name the place of a problem, and derivative estimates."""

from __future__ import annotations

import csv
import json
import os
import re
import zipfile
from pathlib import Path

import jax
import numpy as np
from numpy.typing import ArrayLike

from ...trajectory import read_npz

__all__ = ["CSV_COLUMNS", "CSV_LAYOUT", "check_arrays", "estimate_derivatives",
           "read_trajectories"]


TIME_NAMES = ("t", "time")
TRAJECTORY_NAMES = ("trajectory", "traj", "path", "run", "id", "trajectory_id", "run_id")
ENERGY_NAMES = ("H", "energy")
_STATE = re.compile(r"^(q|p|x)(?:_?(\d+))?$")
_INPUT = re.compile(r"^u(?:_?(\d+))?$")
_DERIVATIVE_FORMS = ("d{s}", "d{s}dt", "d{s}/dt", "{s}_dot", "{s}dot", "d_{s}")

CSV_COLUMNS = (
    ("time", "t or time (or --time-column NAME)"),
    ("trajectory", "optional id: trajectory, traj, path, run or id (or --trajectory-column); "
                   "without one the file is a single trajectory"),
    ("states", "q, p (one degree of freedom); q1..qd, p1..pd; or x1..xn (or --state-columns "
               "a,b,...); the q's come before the p's, as the models expect x = (q, p)"),
    ("inputs", "optional u or u1..um (or --input-columns)"),
    ("derivatives", "optional, one per state: dq, dqdt, dq/dt or q_dot (estimated by "
                    "second-order central differences when absent)"),
    ("energy", "optional H or energy"),
)
"""The CSV layout [`load_trajectories`][sphnn.nn.data.load_trajectories] reads: (role, columns)
pairs."""

CSV_LAYOUT = (
    "One row per sample, a header of named columns: "
    + "; ".join(f"{role}: {text}" for role, text in CSV_COLUMNS)
    + ". Any other column is refused by name (list it in --ignore-columns to skip it). All "
    "trajectories need the same number of rows, strictly increasing time and no NaN/Inf.")
"""The CSV layout in one paragraph (shown by ``sphnn train --help``)."""


def read_trajectories(
    path: str | os.PathLike,
    *,
    time_column: str | None = None,
    trajectory_column: str | None = None,
    state_columns: list[str] | None = None,
    input_columns: list[str] | None = None,
    derivative_columns: list[str] | None = None,
    energy_column: str | None = None,
    ignore_columns: list[str] | None = None,
    log=None,
) -> tuple:
    """The arrays ``(t, x, dx, energy, u, meta)`` of a users' trajectory file
    (``.npz`` or CSV), checked, with derivatives estimated when absent: what
    [`sphnn.nn.data.load_trajectories`][sphnn.nn.data.load_trajectories] wraps in a
    [`Dataset`][sphnn.nn.data.Dataset]."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no data file at {path}")
    if path.suffix == ".npz":
        t, x, dx, energy, u, meta = _read_npz(path)
    elif path.suffix in (".csv", ".txt"):
        t, x, dx, energy, u, meta = _read_csv(path, time_column, trajectory_column,
                                              state_columns, input_columns, derivative_columns,
                                              energy_column, ignore_columns or [])
    else:
        raise ValueError(f"{path}: expected a .npz or .csv file, got {path.suffix!r}")
    check_arrays(t, x, dx, energy, str(path), u=u)
    meta = {**meta, "source": str(path)}
    if dx is None:
        dx, how = estimate_derivatives(t, x)
        meta["derivatives"] = how
    else:
        meta.setdefault("derivatives", "given")
    if log is not None:
        log(f"derivatives: {meta['derivatives']}")
    return t, x, dx, energy, u, meta


def estimate_derivatives(t: ArrayLike, x: ArrayLike, *,
                         order: int = 2) -> tuple[np.ndarray, str]:
    """Time derivatives of sampled states ``x (N, T, n)`` at the times ``t (N, T)``.

    Second-order central differences (``numpy.gradient``: exact for
    quadratics, on non-uniform grids too; one-sided second order at the two
    ends), error ``O(Δt²)`` against ``O(Δt)`` for forward differences; with
    only two times (or ``order=1``), forward differences
    ``(x_{k+1} − x_k)/Δt`` with the last one repeated. Returns the estimate and
    a description of the method used.

    For paths of an SDE neither is an estimate of the drift at ``x_k`` (the
    central difference also sees the noise that led to ``x_k``): the
    drift–diffusion and likelihood losses read the increments ``x_{k+1} − x_k``
    and ignore these derivatives."""
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    if order == 1 or x.shape[1] < 3:
        d = np.diff(x, axis=1) / np.diff(t, axis=1)[..., None]
        return np.concatenate([d, d[:, -1:]], axis=1), "estimated: forward finite differences"
    dx = np.stack([np.gradient(x[i], t[i], axis=0, edge_order=2) for i in range(x.shape[0])])
    return dx, "estimated: second-order central differences"


def _read_npz(path):
    try:
        # The safe reader: a random, truncated or crafted file is named as such
        # (never NumPy's allow_pickle text, never a giant allocation).
        contents = read_npz(path, what="sphnn dataset (.npz)")
    except ValueError as err:
        if "object arrays" in str(err).lower():
            raise ValueError(
                f"{path}: holds object arrays (ragged trajectories?); sphnn needs rectangular "
                f"arrays t (N, T) and x (N, T, n) of equal lengths: resample or trim them"
            ) from err
        raise ValueError(f"{path} is not a readable .npz file: {err}") from err
    except (zipfile.BadZipFile, OSError, EOFError, AttributeError) as err:
        raise ValueError(f"{path} is not a readable .npz file: {err}") from err
    for key in ("t", "x"):
        if key not in contents:
            raise ValueError(f"{path}: missing array {key!r} (found {sorted(contents)}); "
                             f"expected t (T,) or (N, T) and x (N, T, n)")
    meta = {}
    if "meta" in contents:
        try:
            meta = json.loads(str(contents["meta"]))
        except json.JSONDecodeError:
            meta = {}
    meta = {k: v for k, v in meta.items() if k not in ("format", "format_version")}
    t = np.asarray(contents["t"], dtype=float)
    x = np.asarray(contents["x"], dtype=float)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3:
        raise ValueError(f"{path}: x must have shape (N, T, n) or (T, n), got {x.shape}")
    if t.ndim == 1:
        if t.shape[0] != x.shape[1]:
            raise ValueError(
                f"{path}: ragged lengths: t has {t.shape[0]} times but x has {x.shape[1]}"
            )
        t = np.broadcast_to(t, x.shape[:2]).copy()
    arr = lambda k: None if contents.get(k) is None else np.asarray(contents[k], float)
    u = arr("u")
    if u is not None and u.ndim == 2 and x.shape[0] == 1:
        u = u[None]
    return t, x, arr("dx"), arr("energy"), u, meta


def _order_states(names: list[str]) -> list[str]:
    """Recognised state names in the order of ``x = (q, p)``: the q's, the p's
    (each by index), then the x's."""
    def key(c):
        m = _STATE.match(c)
        return ("qpx".index(m.group(1)), int(m.group(2) or 0))

    return sorted(names, key=key)


def _derivative_names(header, states):
    """The derivative column of each state under one naming (``dq`` …), or ``None``."""
    for form in _DERIVATIVE_FORMS:
        names = [form.format(s=s) for s in states]
        if all(n in header for n in names):
            return names
    return None


def _read_csv(path, time_column, trajectory_column, state_columns, input_columns,
              derivative_columns, energy_column, ignore_columns):
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"{path}: empty CSV file") from None
        rows = [r for r in reader if r and any(c.strip() for c in r)]
    if not rows:
        raise ValueError(f"{path}: the CSV has a header but no rows")
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise ValueError(f"{path}: duplicate column names {dup} in header {header}")

    def named(option, name):
        if name is not None and name not in header:
            raise ValueError(f"{path}: no {option} column {name!r} in header {header}")
        return name

    def pick(option, name, candidates, required=False):
        if name is not None:
            return named(option, name)
        found = next((c for c in candidates if c in header), None)
        if found is None and required:
            raise ValueError(
                f"{path}: no {option} column: expected one of {list(candidates)} (or name it: "
                f"--{option}-column NAME / {option}_column=NAME); header {header}")
        return found

    def named_list(option, names):
        missing = [c for c in names if c not in header]
        if missing:
            raise ValueError(f"{path}: {option} columns {missing} not in header {header}")
        return list(names)

    time_column = pick("time", time_column, TIME_NAMES, required=True)
    trajectory_column = pick("trajectory", trajectory_column, TRAJECTORY_NAMES)
    energy_column = pick("energy", energy_column, ENERGY_NAMES)
    ignore = named_list("ignored", ignore_columns)
    taken = {time_column, trajectory_column, energy_column, *ignore}
    if state_columns is None:
        state_columns = _order_states([c for c in header if c not in taken and _STATE.match(c)])
        if not state_columns:
            raise ValueError(
                f"{path}: no state columns recognised in header {header}: expected q, p; "
                f"q1..qd, p1..pd; or x1..xn (or name them: --state-columns a,b)")
    else:
        state_columns = named_list("state", state_columns)
    taken |= set(state_columns)
    if input_columns is None:
        input_columns = [c for c in header if c not in taken and _INPUT.match(c)]
    else:
        input_columns = named_list("input", input_columns)
    taken |= set(input_columns)
    if derivative_columns is None:
        derivative_columns = _derivative_names([c for c in header if c not in taken],
                                               state_columns)
    else:
        derivative_columns = named_list("derivative", derivative_columns)
        if len(derivative_columns) != len(state_columns):
            raise ValueError(f"{path}: {len(derivative_columns)} derivative columns for "
                             f"{len(state_columns)} states {state_columns}")
    taken |= set(derivative_columns or [])
    unknown = [c for c in header if c not in taken]
    if unknown:
        raise ValueError(
            f"{path}: column(s) {unknown} not recognised. Read as time: {time_column!r}, "
            f"trajectory id: {trajectory_column!r}, states: {state_columns}"
            + (f", inputs: {input_columns}" if input_columns else "")
            + ". Name what they are (--state-columns, --input-columns, --trajectory-column, "
            "--time-column) or skip them (--ignore-columns); see `sphnn train --help` for the "
            "layout")

    col = {name: j for j, name in enumerate(header)}
    numeric = [time_column, *state_columns, *input_columns, *(derivative_columns or []),
               *([energy_column] if energy_column else [])]
    values = np.full((len(rows), len(header)), np.nan)
    for r, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(
                f"{path}: row {r + 2} has {len(row)} fields, the header has {len(header)}"
            )
        for c in numeric:
            cell = row[col[c]]
            try:
                values[r, col[c]] = float(cell)
            except ValueError:
                hint = (f"; if it is a trajectory id, pass --trajectory-column {c}"
                        if c in state_columns or c == time_column else "")
                raise ValueError(
                    f"{path}: row {r + 2}, column {c!r}: {cell!r} is not a number{hint}"
                ) from None
    for c in numeric:
        bad = np.flatnonzero(~np.isfinite(values[:, col[c]]))
        if bad.size:
            raise ValueError(
                f"{path}: NaN/Inf in column {c!r} at row {bad[0] + 2} "
                f"({bad.size} bad value(s)); remove or fill them"
            )
    if trajectory_column is None:
        groups = [np.arange(len(rows))]
        names = ["0"]
    else:
        ids = [row[col[trajectory_column]].strip() for row in rows]
        names = list(dict.fromkeys(ids))
        groups = [np.array([r for r, v in enumerate(ids) if v == name]) for name in names]
    lengths = [len(g) for g in groups]
    if len(set(lengths)) > 1:
        a, b = int(np.argmax(lengths)), int(np.argmin(lengths))
        raise ValueError(
            f"{path}: ragged lengths: trajectory {names[a]!r} has {lengths[a]} rows but "
            f"{names[b]!r} has {lengths[b]}; sphnn needs equal lengths (resample or trim)"
        )
    for name, g in zip(names, groups, strict=True):
        t = values[g, col[time_column]]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            r = g[bad[0] + 1]
            hint = ("; several trajectories one after another? name their id column "
                    "(--trajectory-column NAME)" if trajectory_column is None else "")
            raise ValueError(
                f"{path}: time is not strictly increasing in trajectory {name!r} at row {r + 2} "
                f"(t = {t[bad[0] + 1]:.6g} after {t[bad[0]]:.6g}){hint}"
            )
    stack = lambda cols: np.stack([values[g][:, [col[c] for c in cols]] for g in groups])
    t = np.stack([values[g, col[time_column]] for g in groups])
    x = stack(state_columns)
    dx = stack(derivative_columns) if derivative_columns else None
    u = stack(input_columns) if input_columns else None
    energy = np.stack([values[g, col[energy_column]] for g in groups]) if energy_column else None
    meta = {"columns": {"time": time_column, "trajectory": trajectory_column,
                        "state": state_columns, "input": input_columns or None,
                        "derivatives": derivative_columns, "energy": energy_column,
                        "ignored": ignore or None},
            "n_trajectory_ids": len(names), "trajectory_ids": names[:20]}
    return t, x, dx, energy, u, meta


def check_arrays(t, x, dx, energy, where, *, u=None):
    if x.ndim != 3:
        raise ValueError(f"{where}: x must have shape (N, T, n), got {x.shape}")
    if t.shape != x.shape[:2]:
        raise ValueError(
            f"{where}: ragged lengths: t has shape {t.shape} but x has {x.shape[:2]} times"
        )
    if x.shape[1] < 2:
        raise ValueError(f"{where}: trajectories need at least 2 times, got {x.shape[1]}")
    for name, a in (("t", t), ("x", x), ("dx", dx), ("energy", energy), ("u", u)):
        if a is None:
            continue
        if name == "dx" and a.shape != x.shape:
            raise ValueError(f"{where}: dx must have the shape of x {x.shape}, got {a.shape}")
        if name == "energy" and a.shape != x.shape[:2]:
            raise ValueError(f"{where}: energy must have shape {x.shape[:2]}, got {a.shape}")
        if name == "u" and (a.ndim != 3 or a.shape[:2] != x.shape[:2]):
            raise ValueError(f"{where}: u must have shape ({x.shape[0]}, {x.shape[1]}, m), "
                             f"got {a.shape}")
        if isinstance(a, jax.core.Tracer):
            continue
        finite = np.isfinite(a)
        if not finite.all():
            idx = np.argwhere(~finite)[0]
            raise ValueError(
                f"{where}: NaN/Inf in {name} at trajectory {idx[0]}"
                + (f", time index {idx[1]}" if len(idx) > 1 else "")
            )
    if not isinstance(t, jax.core.Tracer):
        bad = np.argwhere(np.diff(t, axis=1) <= 0)
        if bad.size:
            i, k = bad[0]
            raise ValueError(
                f"{where}: time is not strictly increasing in trajectory {i} at index {k + 1} "
                f"(t = {t[i, k + 1]:.6g} after {t[i, k]:.6g})"
            )
