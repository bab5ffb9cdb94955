"""Paths sharded over devices: the mesh a run uses and the shardings of its arrays.

[`sphnn.solve`][sphnn.solve.solve] splits the path axis over a one-dimensional
``jax.sharding.Mesh`` (by default every device of ``jax.devices()``: all
local devices, and in a ``jax.distributed`` run those of every process) and
lets XLA's SPMD partitioner run each device's share: arrays are placed with
``NamedSharding(mesh, PartitionSpec("paths"))`` and the loop carries are
constrained to it, so the returned arrays stay sharded ``jax.Array`` s
(``sol.x.sharding``). Every path's arithmetic is the same on any number of
devices and the random streams do not depend on the split (JAX's
partitionable Threefry), so the numbers are the same bits on 1, 2 or 8 CPU
devices. A path count that the devices do not divide runs on the largest
number of them that divides it.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "paths"


def path_mesh(devices=None, mesh: Mesh | None = None) -> Mesh | None:
    """The mesh of a run: ``mesh`` as given (its first axis carries the
    paths), else ``devices`` (a list of devices or a count of the first
    ones of ``jax.devices()``), else every device. ``None`` for one device."""
    if mesh is not None:
        if devices is not None:
            raise ValueError("pass devices= or mesh=, not both")
        if not isinstance(mesh, Mesh):
            raise ValueError(f"mesh must be a jax.sharding.Mesh, got {type(mesh).__name__}")
        devs = list(np.asarray(mesh.devices).reshape(-1))
        name = mesh.axis_names[0]
    else:
        available = jax.devices()
        if devices is None:
            devs = available
        elif isinstance(devices, int) and not isinstance(devices, bool):
            if not 1 <= devices <= len(available):
                raise ValueError(f"devices must be between 1 and {len(available)} (the devices "
                                 f"of jax.devices()), got {devices}")
            devs = available[:devices]
        else:
            devs = list(devices)
            if not devs or not all(isinstance(d, jax.Device) for d in devs):
                raise ValueError("devices must be a count or a non-empty list of jax devices, "
                                 f"got {devices!r}")
        name = AXIS
    if len(devs) == 1:
        return None
    return Mesh(np.asarray(devs), (name,))


def fitted(mesh: Mesh | None, n_paths: int) -> Mesh | None:
    """The mesh restricted to the largest number of its devices that divides
    ``n_paths`` (``None`` when that is one device)."""
    if mesh is None:
        return None
    devs = list(np.asarray(mesh.devices).reshape(-1))
    d = max(k for k in range(1, len(devs) + 1) if n_paths % k == 0)
    if d == 1:
        return None
    if d == len(devs):
        return mesh
    return Mesh(np.asarray(devs[:d]), mesh.axis_names[:1])


def along_paths(mesh: Mesh) -> NamedSharding:
    """Sharding of an array whose first axis is the paths."""
    return NamedSharding(mesh, PartitionSpec(mesh.axis_names[0]))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def put(x, sharding: NamedSharding):
    """Place a host value with ``sharding``; works when the mesh spans several
    processes (each process supplies its own shards of the same value)."""
    if isinstance(x, jax.Array) and x.sharding == sharding:
        return x
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    value = np.asarray(x)
    return jax.make_array_from_callback(value.shape, sharding, lambda idx: value[idx])


def constrain(x, mesh: Mesh | None):
    """``with_sharding_constraint`` of a paths-first array (no-op without a mesh)."""
    if mesh is None or x is None:
        return x
    return jax.lax.with_sharding_constraint(x, along_paths(mesh))


__all__ = ["AXIS", "along_paths", "constrain", "fitted", "path_mesh", "put", "replicated"]
