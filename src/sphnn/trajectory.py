"""Simulated (or observed) paths: states, ports, increments, and how they were made.

Saved as ``.npz`` with a JSON ``meta`` string, never pickle, so that a file
can be read by anything that reads NumPy archives.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
import zlib
from pathlib import Path

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

FORMAT_VERSION = 1


class Trajectory(eqx.Module):
    """Paths of a system.

    **Attributes**

    - `t`: ``(T,)`` saved times.
    - `x`: ``(P, T, n)`` states per path and time.
    - `u`, `y`: ``(P, T, m_u)`` input and power-conjugate output at the saved times.
    - `dW`: ``(P, T−1, M)`` Brownian increments between saved times (for the
      energy ledger's martingale term).
    - `balance`: per-interval discrete energy balance terms reported by an
      implicit scheme, each ``(P, T−1)``.
    - `meta`: JSON-serialisable description: system name and parameters, scheme,
      ``dt``, seed/key, convention, sphnn version, and ``parts`` (subsystem
      name -> ``[start, stop)`` state slice) for interconnected systems.
    """

    # NumPy arrays too (a loaded file's stay on the host); the shapes, listed above,
    # are checked by __check_init__ with errors that name the field.
    t: Float[Array | np.ndarray, "..."]
    x: Float[Array | np.ndarray, "..."]
    u: Float[Array | np.ndarray, "..."] | None = None
    y: Float[Array | np.ndarray, "..."] | None = None
    dW: Float[Array | np.ndarray, "..."] | None = None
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

    def to_csv(self, path: str | os.PathLike, *, overwrite: bool = False,
               states: list[str] | None = None) -> Path:
        """Write the paths as a CSV table ``trajectory, t, q, p[, u]`` (one row per
        path and time; see [`sphnn.tabular`][sphnn.tabular]), which ``sphnn train --data`` and
        [`sphnn.nn.load_trajectories`][sphnn.nn.load_trajectories] read back."""
        from .tabular import trajectory_to_csv

        return trajectory_to_csv(self, path, overwrite=overwrite, states=states)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Trajectory:
        """Read a file written by `save` (no pickle is ever loaded)."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no trajectory file at {path}")
        what = "sphnn trajectory (an .npz written by `sphnn simulate` or Trajectory.save)"
        contents = read_npz(path, what=what)
        for key in ("t", "x", "meta"):
            if key not in contents:
                raise TrajectoryFileError(f"{path} is not a {what}: missing array {key!r} "
                                          f"(found {sorted(contents)})")
        meta = _meta(path, contents.pop("meta"))
        balance = {
            k.removeprefix("balance__"): contents.pop(k)
            for k in list(contents)
            if k.startswith("balance__")
        }
        arrays = _checked_arrays(path, contents, balance)
        return cls(**arrays, balance=balance or None, meta=meta)


class TrajectoryFileError(ValueError):
    """A file that is not a readable sphnn ``.npz`` (not a zip archive, truncated,
    pickled or non-numeric arrays, inconsistent shapes, bad meta)."""


_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")


def read_npz(path: str | os.PathLike, *, what: str = "NumPy .npz archive") -> dict:
    """The arrays of an ``.npz`` file, read without pickle and without trusting
    its headers: the zip signature is checked first, every member must be a
    ``.npy`` of a plain (non-object) dtype whose declared shape fits the bytes
    the member holds, so a random, truncated or crafted file gives a
    [`TrajectoryFileError`][sphnn.trajectory.TrajectoryFileError] saying what it is not (never
    NumPy's ``allow_pickle`` text, never a giant allocation)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except IsADirectoryError:
        raise TrajectoryFileError(f"{path} is not a readable {what}: it is a folder") from None
    if head not in _ZIP_MAGIC:
        kind = "it is empty" if not head else (
            "it holds a single array, not an .npz archive" if head.startswith(b"\x93NUM")
            else f"it is not a zip archive (it starts with {head!r})")
        raise TrajectoryFileError(f"{path} is not a readable {what}: {kind}")
    out = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                name = info.filename
                if not name.endswith(".npy"):
                    raise TrajectoryFileError(
                        f"{path} is not a readable {what}: member {name!r} is not a .npy "
                        f"array")
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read_header(f)
                    header_size = f.tell()
                if dtype.hasobject:
                    raise TrajectoryFileError(
                        f"{path} is not a readable {what}: array {name[:-4]!r} holds Python "
                        f"objects (pickle), which sphnn never writes or loads")
                need = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
                if need != info.file_size - header_size:
                    raise TrajectoryFileError(
                        f"{path} is not a readable {what}: array {name[:-4]!r} is truncated or "
                        f"corrupt (its header "
                        f"declares {shape} {dtype}, {need} bytes; the file holds "
                        f"{info.file_size - header_size})")
                with zf.open(info) as f:
                    out[name[:-4]] = np.lib.format.read_array(f, allow_pickle=False)
    except TrajectoryFileError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError, KeyError,
            NotImplementedError, SyntaxError, TypeError, OverflowError, MemoryError,
            zlib.error) as err:
        raise TrajectoryFileError(f"{path} is not a readable {what}: truncated or corrupt "
                                  f"({type(err).__name__}: {err})") from err
    return out


def _meta(path, raw) -> dict:
    if raw.dtype.kind not in "US" or raw.shape != ():
        raise TrajectoryFileError(f"{path}: meta must be one JSON string, got an array of "
                                  f"dtype {raw.dtype} and shape {raw.shape}")
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as err:
        raise TrajectoryFileError(f"{path}: meta is not JSON ({err})") from err
    if not isinstance(meta, dict):
        raise TrajectoryFileError(f"{path}: meta must be a JSON object ({{...}}), got a JSON "
                                  f"{type(meta).__name__}")
    for key in ("params", "parts"):
        if key in meta and meta[key] is not None and not isinstance(meta[key], dict):
            raise TrajectoryFileError(f"{path}: meta[{key!r}] must be a JSON object, got "
                                      f"{type(meta[key]).__name__}")
    return meta


def _checked_arrays(path, contents, balance) -> dict:
    """``t``, ``x``, ``u``, ``y``, ``dW`` of a file: real numbers of consistent shapes,
    finite states and strictly increasing times."""
    arrays = {}
    for key in ("t", "x", "u", "y", "dW"):
        a = contents.get(key)
        if a is None:
            arrays[key] = None
            continue
        if a.dtype.kind not in "fiu" or a.dtype.kind == "b":
            raise TrajectoryFileError(f"{path}: array {key!r} must hold real numbers, got "
                                      f"dtype {a.dtype}")
        arrays[key] = a if a.dtype.kind == "f" else a.astype(np.float64)
    x, t = arrays["x"], arrays["t"]
    if x.ndim != 3 or x.shape[1] < 1:
        raise TrajectoryFileError(f"{path}: x must have shape (paths, times, n), got {x.shape}")
    P, T, _ = x.shape
    if t.shape != (T,):
        raise TrajectoryFileError(f"{path}: t must have shape ({T},) to match x, got {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise TrajectoryFileError(f"{path}: t must be finite and strictly increasing")
    if not np.all(np.isfinite(x)):
        p, k = np.argwhere(~np.isfinite(x))[0][:2]
        raise TrajectoryFileError(f"{path}: x is not finite (first at path {p}, time {t[k]:g})")
    for key, lead in (("u", (P, T)), ("y", (P, T)), ("dW", (P, T - 1))):
        a = arrays[key]
        if a is not None and (a.ndim != 3 or a.shape[:2] != lead):
            raise TrajectoryFileError(f"{path}: {key} must have shape {lead + ('m',)}, got "
                                      f"{a.shape}")
    for k, v in balance.items():
        if v.dtype.kind != "f" or v.shape != (P, T - 1):
            raise TrajectoryFileError(f"{path}: balance term {k!r} must be float ({P}, {T - 1}),"
                                      f" got {v.dtype} {v.shape}")
    return arrays


def save_npz(path: str | os.PathLike, arrays: dict, meta: dict, *, overwrite: bool) -> Path:
    """Write ``arrays`` and a JSON ``meta`` string to ``path`` (``.npz``, no pickle).

    Refuses to replace an existing file unless ``overwrite``; written to a
    temporary file and renamed, so a crash never leaves half a file; its mode
    honours the umask, as ``open`` does."""
    from .filemodes import honour_umask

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
        honour_umask(tmp)  # mkstemp makes 0600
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
