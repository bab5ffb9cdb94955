"""Saved trajectory files (``.npz``): rebuild the reference system named in a
file's meta and check its passivity. This is where a file meets the registry
of reference systems, so that the passivity tests ([`sphnn.energy`][sphnn.energy]) never
import it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import systems
from .energy import PassivityReport, check_passivity
from .resources import check_analysis_memory, expected_state_dim
from .trajectory import Trajectory

__all__ = ["check_passivity_file", "reference_meta", "system_from_meta"]


def reference_meta(traj: Trajectory, path: str | Path = "the trajectory") -> tuple[str, dict]:
    """``(name, params)`` of the reference system in ``traj.meta``, checked: the
    name is in ``sphnn.systems.REGISTRY`` and the file's states fit the system
    (checked before anything is built: a meta asking for ``N = 10⁸`` would
    allocate gigabytes)."""
    meta = traj.meta or {}
    name = meta.get("system")
    if name is None or name not in systems.REGISTRY:
        raise ValueError(f"{path}: the system {name!r} in the file's meta is not a reference "
                         "system, so it cannot be rebuilt; call "
                         "sphnn.check_passivity(system, traj)")
    params = meta.get("params") or {}
    n = expected_state_dim(name, params)
    if n is not None and n != traj.state_dim:
        raise ValueError(f"{path}: the meta asks for {name} with {params}, a system of "
                         f"{n} states, but the file holds states of dimension {traj.state_dim}")
    return name, params


def system_from_meta(traj: Trajectory, path: str | Path = "the trajectory"):
    """The reference system ``sphnn.systems.get(meta['system'], **meta['params'])``
    that produced ``traj`` ([`reference_meta`][sphnn.saved.reference_meta] checks the meta
    first)."""
    name, params = reference_meta(traj, path)
    return systems.get(name, **params)


def check_passivity_file(path: str | Path, kind: str = "weak", confidence: float = 0.99,
                         **kwargs) -> PassivityReport:
    """[`sphnn.check_passivity`][sphnn.check_passivity] of a saved trajectory (``.npz``), with the
    system rebuilt from the file's meta ([`system_from_meta`][sphnn.saved.system_from_meta]): what
    ``sphnn passivity FILE.npz`` runs."""
    traj = Trajectory.load(path)
    meta = traj.meta or {}
    name, params = reference_meta(traj, path)
    check_analysis_memory(traj.n_paths, traj.n_times, traj.state_dim,
                          0 if traj.dW is None else np.shape(traj.dW)[-1])
    system = systems.get(name, **params)
    report = check_passivity(system, traj, kind=kind, confidence=confidence, **kwargs)
    report.details.update(file=str(path), system=name, scheme=meta.get("scheme"),
                          dt=meta.get("dt"), n_paths=traj.n_paths)
    return report
