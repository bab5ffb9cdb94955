"""Fan-out of independent jobs (seeds, parameter sweeps, experiments).

[`map_jobs`][sphnn.fanout.map_jobs] runs ``fn(item)`` for every item: as Ray tasks when Ray is
installed (the optional extra ``sphnn[ray]``; a local ``ray.init()`` unless a
cluster is already connected), else one after another. Each job is a pure
function of its item (its own ``jax.random`` key), so the results are the same
either way, in the order of the items. Paths of *one* run are split over
devices by [`sphnn.sharding`][sphnn.sharding], not here.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Iterable

BACKENDS = ("auto", "ray", "serial")


def ray_available() -> bool:
    return importlib.util.find_spec("ray") is not None


def map_jobs(fn: Callable, items: Iterable, *, backend: str = "auto",
             num_cpus: int | None = None, x64: bool | None = None) -> list:
    """``[fn(item) for item in items]``, in parallel with Ray when available.

    ``backend``: ``"auto"`` (Ray if installed, else serial), ``"ray"`` (an
    error without Ray) or ``"serial"``. ``num_cpus``: CPUs of a local Ray
    instance (default: all). ``x64``: the JAX precision of the workers
    (default: this process's)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    items = list(items)
    use_ray = backend == "ray" or (backend == "auto" and ray_available() and len(items) > 1)
    if use_ray and not ray_available():
        raise ValueError("backend='ray' needs Ray: install the extra (uv add --optional ray ray, "
                         "or pip install 'sphnn[ray]')")
    if not use_ray:
        return [fn(item) for item in items]
    import jax
    import ray  # pyright: ignore[reportMissingImports]  (an optional extra)

    if x64 is None:
        x64 = bool(jax.config.jax_enable_x64)
    if not ray.is_initialized():
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
    remote = ray.remote(_call)
    return ray.get([remote.remote(fn, item, x64) for item in items])


def _call(fn, item, x64):
    import jax

    jax.config.update("jax_enable_x64", x64)
    return fn(item)


__all__ = ["BACKENDS", "map_jobs", "ray_available"]
