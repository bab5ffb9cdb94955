"""Simulated (or observed) paths: states, ports, increments, and how they were made.

Saved as ``.npz`` with a JSON ``meta`` string, never pickle, so that a file
can be read by anything that reads NumPy archives.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

FORMAT_VERSION = 1


class Trajectory(eqx.Module):
    """Paths of a system.

    Attributes
    ----------
    t: ``(T,)`` saved times.
    x: ``(P, T, n)`` states per path and time.
    u, y: ``(P, T, m_u)`` input and power-conjugate output at the saved times.
    dW: ``(P, T−1, M)`` Brownian increments between saved times (for the
        energy ledger's martingale term).
    balance: per-interval discrete energy balance terms reported by an
        implicit scheme, each ``(P, T−1)``.
    meta: JSON-serialisable description: system name and parameters, scheme,
        ``dt``, seed/key, convention, sphnn version, and ``parts`` (subsystem
        name -> ``[start, stop)`` state slice) for interconnected systems.
    """

    t: Float[Array, " T"]
    x: Float[Array, "P T n"]
    u: Float[Array, "P T m"] | None = None
    y: Float[Array, "P T m"] | None = None
    dW: Float[Array, "P Tm1 M"] | None = None
    balance: dict | None = None
    meta: dict = eqx.field(default_factory=dict)

    def __check_init__(self):
        if np.ndim(self.x) != 3:
            raise ValueError(f"x must have shape (paths, times, n), got {np.shape(self.x)}")
        if np.shape(self.t) != (np.shape(self.x)[1],):
            raise ValueError(
                f"t must have shape ({np.shape(self.x)[1]},) to match x, got {np.shape(self.t)}"
            )

    @property
    def n_paths(self) -> int:
        return int(np.shape(self.x)[0])

    @property
    def n_times(self) -> int:
        return int(np.shape(self.x)[1])

    @property
    def state_dim(self) -> int:
        return int(np.shape(self.x)[2])

    def part(self, name: str) -> Trajectory:
        """The states of one named subsystem of an interconnection."""
        parts = self.meta.get("parts") or {}
        if name not in parts:
            raise KeyError(f"no subsystem named {name!r}; known parts: {sorted(parts)}")
        start, stop = parts[name]
        meta = {**self.meta, "parts": {}, "part_of": self.meta.get("system"), "part": name}
        return Trajectory(self.t, self.x[:, :, start:stop], meta=meta)

    # ------------------------------------------------------------- storage
    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write ``path`` (``.npz``). Refuses to replace an existing file unless
        ``overwrite=True``; written atomically (temporary file, then rename)."""
        arrays = {"t": np.asarray(self.t), "x": np.asarray(self.x)}
        for field in ("u", "y", "dW"):
            value = getattr(self, field)
            if value is not None:
                arrays[field] = np.asarray(value)
        for k, v in (self.balance or {}).items():
            arrays[f"balance__{k}"] = np.asarray(v)
        return save_npz(path, arrays, {**self.meta, "format_version": FORMAT_VERSION},
                        overwrite=overwrite)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Trajectory:
        """Read a file written by :meth:`save` (no pickle is ever loaded)."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no trajectory file at {path}")
        try:
            data = np.load(path, allow_pickle=False)
            if not isinstance(data, np.lib.npyio.NpzFile):  # a bare .npy under a .npz name
                raise ValueError("a single array, not an .npz archive")
            with data:
                contents = {k: data[k] for k in data.files}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
            raise ValueError(f"{path} is not a readable sphnn trajectory (.npz): {err}") from err
        for key in ("t", "x", "meta"):
            if key not in contents:
                raise ValueError(f"{path} is not a sphnn trajectory: missing array {key!r}")
        try:
            meta = json.loads(str(contents.pop("meta")))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not a sphnn trajectory: meta is not JSON ({err})") from err
        balance = {
            k.removeprefix("balance__"): contents.pop(k)
            for k in list(contents)
            if k.startswith("balance__")
        }
        return cls(
            t=contents["t"], x=contents["x"], u=contents.get("u"), y=contents.get("y"),
            dW=contents.get("dW"), balance=balance or None, meta=meta,
        )


def save_npz(path: str | os.PathLike, arrays: dict, meta: dict, *, overwrite: bool) -> Path:
    """Write ``arrays`` and a JSON ``meta`` string to ``path`` (``.npz``, no pickle).

    Refuses to replace an existing file unless ``overwrite``; written to a
    temporary file and renamed, so a crash never leaves half a file."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"path must end in .npz, got {str(path)!r}")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (CLI: --force) to replace it")
    arrays = {**arrays, "meta": np.asarray(json.dumps(meta, default=_json_default))}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".npz", dir=path.parent)
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _json_default(obj):
    if isinstance(obj, np.generic | np.ndarray):
        return obj.tolist()
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"meta value of type {type(obj).__name__} is not JSON-serialisable")
