"""Run by tests/test_scale.py in subprocesses: the same runs on 1, 2 or 8 CPU
devices (``XLA_FLAGS=--xla_force_host_platform_device_count=8``) or as one
process of a two-process ``jax.distributed`` run; writes the results to
``argv[1]`` (``.npz``; process 0 only)."""

import os
import sys

if os.environ.get("SPHNN_COORDINATOR"):
    from sphnn.distributed import initialize

    initialize()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import sphnn  # noqa: E402
from sphnn.systems import mass_spring  # noqa: E402

sphnn.enable_x64()
system = mass_spring(c=0.3, sigma=0.5)
x0 = jnp.array([1.0, 0.0])
counts = [int(c) for c in sys.argv[2].split(",")] if len(sys.argv) > 2 else [None]
out = {}
for d in counts:
    sol = sphnn.solve(system, x0, 0.5, 0.01, key=jax.random.key(1), n_paths=512, save_every=10,
                      devices=d)
    obs = sphnn.solve(system, x0, 0.5, 0.01, key=jax.random.key(1), n_paths=2048,
                      save_every=10, observe={"H": "H", "m": "moments"}, chunk_size=1024,
                      devices=d)
    x = sol.x
    if not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        x = multihost_utils.process_allgather(x, tiled=True)
    tag = "all" if d is None else str(d)
    out[f"x_{tag}"] = np.asarray(x)
    out[f"Hmean_{tag}"] = np.asarray(obs.observed["H"]["mean"])
    out[f"Hvar_{tag}"] = np.asarray(obs.observed["H"]["var"])
    out[f"xxmean_{tag}"] = np.asarray(obs.observed["m"]["xx"]["mean"])
    out[f"spec_{tag}"] = np.asarray(str(getattr(sol.x.sharding, "spec", "single")))
    out[f"ndev_{tag}"] = np.asarray(jax.device_count())
if jax.process_index() == 0:
    np.savez(sys.argv[1], **out)
if os.environ.get("SPHNN_COORDINATOR"):
    sys.stdout.flush()
    jax.distributed.shutdown()
    os._exit(0)  # the Gloo threads may keep a finished process alive
