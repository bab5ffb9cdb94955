"""Checkpoints of learned models: [`save`][sphnn.nn.checkpoints.save] writes a folder
with ``model.eqx`` (``eqx.tree_serialise_leaves``) and ``config.json`` (the model
class, its constructor arguments, dtype, leaf-file size and SHA-256), atomically
and never by pickle; [`load`][sphnn.nn.checkpoints.load] reads it back, and a
truncated, corrupt or mismatched checkpoint raises
[`CheckpointError`][sphnn.nn.checkpoints.CheckpointError] saying which.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from ..filemodes import honour_umask
from ..version import __version__
from .models import MODELS

CHECKPOINT_FORMAT = "sphnn.nn checkpoint"
CHECKPOINT_VERSION = 1
LEAVES_FILE = "model.eqx"
CONFIG_FILE = "config.json"


class CheckpointError(ValueError):
    """A checkpoint folder that cannot be read back: missing, truncated, corrupt
    or not matching its config."""


def _dtype_of(model) -> str:
    leaves = jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))
    return str(leaves[0].dtype) if leaves else "float32"


def save(directory: str | os.PathLike, model: eqx.Module, *, config: dict | None = None) -> Path:
    """Write a checkpoint folder: ``model.eqx`` (the leaves, by
    ``eqx.tree_serialise_leaves``) and ``config.json`` (``model.class``,
    ``model.kwargs``, ``dtype``, the leaves' byte size and SHA-256, plus
    ``config`` under ``"run"``).

    The pair is replaced as one unit: both files are written in full to
    temporaries first, the new config is kept as ``config.json.pending`` while
    the two renames run (with Ctrl-C deferred), so an interrupt or a crash at
    any point leaves a pair that [`load`][sphnn.nn.checkpoints.load] reads (the old one, or the new
    one through the pending config), and no temporary file behind."""
    name = type(model).__name__
    if name not in MODELS or not hasattr(model, "config"):
        raise TypeError(f"save: {name} is not one of the sphnn.nn models {sorted(MODELS)}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for stale in directory.glob(".*.partial-*"):  # left by a killed process
        stale.unlink(missing_ok=True)
    leaves_tmp = cfg_tmp = None
    try:
        fd, leaves_tmp = tempfile.mkstemp(prefix=f".{LEAVES_FILE}.partial-", dir=directory)
        os.close(fd)
        eqx.tree_serialise_leaves(leaves_tmp, model)
        honour_umask(leaves_tmp)  # mkstemp makes 0600
        blob = Path(leaves_tmp).read_bytes()
        cfg = {
            "format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
            "model": {"class": name, "kwargs": model.config()},
            "dtype": _dtype_of(model), "n_params": model.n_params(),
            "leaves": {"file": LEAVES_FILE, "bytes": len(blob),
                       "sha256": hashlib.sha256(blob).hexdigest()},
            "sphnn_version": __version__,
        }
        if config:
            cfg["run"] = config
        fd, cfg_tmp = tempfile.mkstemp(prefix=f".{CONFIG_FILE}.partial-", dir=directory)
        honour_umask(cfg_tmp)
        with os.fdopen(fd, "w") as f:
            json.dump(cfg, f, indent=2, default=_json_default)
            f.flush()
            os.fsync(f.fileno())
        with _interrupts_deferred():
            pending = directory / PENDING_FILE
            os.replace(cfg_tmp, pending)
            cfg_tmp = None
            os.replace(leaves_tmp, directory / LEAVES_FILE)
            leaves_tmp = None
            os.replace(pending, directory / CONFIG_FILE)
    finally:
        for tmp in (leaves_tmp, cfg_tmp):
            if tmp is not None and os.path.exists(tmp):
                os.remove(tmp)
    return directory


PENDING_FILE = CONFIG_FILE + ".pending"


class _interrupts_deferred:
    """Hold back SIGINT (Ctrl-C) for the few renames that commit a checkpoint,
    then deliver it; a no-op outside the main thread."""

    def __enter__(self):
        import signal
        import threading

        self._old = None
        self._hit = False
        if threading.current_thread() is threading.main_thread():
            def hold(signum, frame):
                self._hit = True

            self._old = signal.signal(signal.SIGINT, hold)
        return self

    def __exit__(self, *exc):
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            if self._hit:
                raise KeyboardInterrupt
        return False


# Bounds of the integer constructor arguments a checkpoint may ask for: a
# crafted config.json (width = 10⁹, or −3) is refused before anything is built.
_INT_LIMITS = {"state_dim": (1, 1 << 20), "width": (1, 1 << 16), "depth": (0, 64),
               "force_width": (1, 1 << 16), "force_depth": (0, 64), "noise_dim": (1, 1 << 20)}


def _check_kwargs(cfg_path, cls_name, kwargs) -> None:
    import inspect

    if not isinstance(kwargs, dict):
        raise CheckpointError(f"{cfg_path}: model.kwargs must be a JSON object, got "
                              f"{type(kwargs).__name__}")
    params = inspect.signature(MODELS[cls_name]).parameters
    unknown = sorted(set(kwargs) - set(params) - {"key"})
    if unknown or "key" in kwargs:
        raise CheckpointError(f"{cfg_path}: {cls_name} takes no argument(s) "
                              f"{unknown or ['key']}; expected some of "
                              f"{sorted(set(params) - {'key'})}")
    for k, v in kwargs.items():
        if k in _INT_LIMITS and v is not None:
            lo, hi = _INT_LIMITS[k]
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise CheckpointError(f"{cfg_path}: model.kwargs.{k} must be an integer in "
                                      f"[{lo}, {hi}], got {v!r}")
        elif isinstance(v, float) and not math.isfinite(v):
            raise CheckpointError(f"{cfg_path}: model.kwargs.{k} must be finite, got {v}")


def _leaves_path(directory: Path, cfg_path, leaves) -> Path:
    """``leaves.file``, confined to the checkpoint folder (a plain file name)."""
    name = leaves.get("file", LEAVES_FILE) if isinstance(leaves, dict) else None
    if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
        raise CheckpointError(f"{cfg_path}: leaves.file must be a file name inside the "
                              f"checkpoint folder, got {name!r}")
    return directory / name


def _read_config(directory: Path):
    """The config of a checkpoint: ``config.json``, or the pending one when a save
    was interrupted after its leaves were in place (its SHA-256 tells)."""
    cfg_path = directory / CONFIG_FILE
    pending = directory / PENDING_FILE
    if pending.exists():
        try:
            cfg = json.loads(pending.read_text())
            leaves = cfg["leaves"]
            blob = _leaves_path(directory, pending, leaves).read_bytes()
            if hashlib.sha256(blob).hexdigest() == leaves.get("sha256"):
                return pending, cfg
        except (OSError, ValueError, KeyError, TypeError, CheckpointError):
            pass
    if not cfg_path.exists():
        raise CheckpointError(f"{directory}: no {CONFIG_FILE}; not a sphnn.nn checkpoint folder")
    try:
        cfg = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{cfg_path} is not valid JSON (corrupt?): {err}") from err
    if not isinstance(cfg, dict):
        raise CheckpointError(f"{cfg_path}: expected a JSON object, got "
                              f"{type(cfg).__name__}; not a sphnn.nn checkpoint")
    return cfg_path, cfg


def load(directory: str | os.PathLike) -> eqx.Module:
    """The trained model from a checkpoint folder (e.g. ``sphnn train --out DIR``).

    Raises [`CheckpointError`][sphnn.nn.checkpoints.CheckpointError] for a missing or unreadable
    config,
    an unknown model class, a truncated or corrupt ``model.eqx`` (size or SHA-256
    differs from the config), a dtype that JAX's current precision cannot
    hold, or leaves that do not fit the skeleton the config describes."""
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise CheckpointError(f"{directory} is not a folder; expected a sphnn.nn checkpoint "
                              f"folder (config.json + model.eqx)")
    cfg_path, cfg = _read_config(directory)
    if cfg.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{cfg_path}: not a sphnn.nn checkpoint (format "
                              f"{cfg.get('format')!r})")
    if not isinstance(cfg.get("format_version", 0), int) or \
            cfg.get("format_version", 0) > CHECKPOINT_VERSION:
        raise CheckpointError(f"{cfg_path}: format version {cfg['format_version']} is newer "
                              f"than this sphnn reads ({CHECKPOINT_VERSION})")
    try:
        cls_name = cfg["model"]["class"]
        kwargs = cfg["model"]["kwargs"]
        leaves = cfg["leaves"]
    except (KeyError, TypeError) as err:
        raise CheckpointError(f"{cfg_path}: missing entry {err}") from err
    if not isinstance(cls_name, str) or cls_name not in MODELS:
        raise CheckpointError(f"{cfg_path}: unknown model class {cls_name!r}; "
                              f"expected one of {sorted(MODELS)}")
    _check_kwargs(cfg_path, cls_name, kwargs)
    kwargs = dict(kwargs)
    blob_path = _leaves_path(directory, cfg_path, leaves)
    if not blob_path.is_file():
        raise CheckpointError(f"{directory}: {blob_path.name} is missing")
    blob = blob_path.read_bytes()
    if len(blob) != leaves.get("bytes"):
        raise CheckpointError(
            f"{blob_path} is truncated or corrupt: {len(blob)} bytes, the config says "
            f"{leaves.get('bytes')}"
        )
    if hashlib.sha256(blob).hexdigest() != leaves.get("sha256"):
        raise CheckpointError(f"{blob_path} is corrupt: its SHA-256 differs from the config's")
    want = cfg.get("dtype", "float32")
    have = str(jnp.zeros(()).dtype)
    if want == "float64" and have != "float64":
        raise CheckpointError(
            f"{directory} holds a float64 model but JAX runs in float32; call "
            f"sphnn.enable_x64() (or set JAX_ENABLE_X64=1) before loading"
        )
    # Before building anything: every model holds an MLP (state_dim → width, depth
    # hidden layers), so its leaves take at least this many bytes of the file.
    n_in, width, depth = (kwargs.get("state_dim", 2), kwargs.get("width", 64),
                          kwargs.get("depth", 2))
    need = 4 * (n_in * width + max(depth - 1, 0) * width * width + width if depth else n_in)
    if need > len(blob):
        raise CheckpointError(
            f"{blob_path} ({len(blob)} bytes) cannot hold the {cls_name} that {cfg_path} "
            f"describes ({need} bytes of parameters): the config does not match the leaves")
    try:
        skeleton = MODELS[cls_name](**kwargs)
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{cfg_path}: cannot rebuild {cls_name}({kwargs}): {err}") from err
    if want == "float32" and have == "float64":
        skeleton = jax.tree_util.tree_map(
            lambda a: a.astype(jnp.float32) if eqx.is_inexact_array(a) else a, skeleton)
    try:
        with open(blob_path, "rb") as f:
            model = eqx.tree_deserialise_leaves(f, skeleton)
    except (RuntimeError, ValueError, OSError, EOFError) as err:
        raise CheckpointError(
            f"{blob_path} does not match the {cls_name} described by {cfg_path}: {err}"
        ) from err
    return model


def write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.partial-", dir=path.parent)
    honour_umask(tmp)  # mkstemp makes 0600
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2, default=_json_default)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _json_default(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, float | int | str):
        return obj
    return str(obj)


__all__ = ["CONFIG_FILE", "CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "LEAVES_FILE",
           "CheckpointError", "load", "save", "write_json"]
