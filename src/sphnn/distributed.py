"""Several hosts: one process per host, started with ``jax.distributed``.

Each process calls [`initialize`][sphnn.distributed.initialize] (``jax.distributed.initialize`` with
the coordinator's address, the number of processes and its own id) before any
other JAX call; from then on ``jax.devices()`` lists the devices of every
process, and [`sphnn.solve`][sphnn.solve.solve] / [`sphnn.simulate`][sphnn.simulate.simulate] split
the paths over all of them: each process integrates its own share, and the streaming
statistics (``observe=``) are reduced over every process, so each process
holds the same (replicated) statistics, identical to a one-process run.

On a cluster, run one process per host with::

    SPHNN_COORDINATOR=host0:1234 SPHNN_NUM_PROCESSES=4 SPHNN_PROCESS_ID=<i> \\
        sphnn simulate mass_spring --paths 1000000 --observe H --distributed ...

(or call ``sphnn.distributed.initialize("host0:1234", 4, i)``). On one
machine, [`launch`][sphnn.distributed.launch] starts ``n`` such processes on the loopback address
(``python -m sphnn.distributed -n 2 -- sphnn simulate ... --distributed``).
CPU processes exchange data over Gloo; GPU processes over NCCL.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys

ENV = ("SPHNN_COORDINATOR", "SPHNN_NUM_PROCESSES", "SPHNN_PROCESS_ID")


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> tuple[int, int]:
    """Join a multi-process run (``jax.distributed.initialize``); arguments
    default to the ``SPHNN_COORDINATOR``, ``SPHNN_NUM_PROCESSES`` and
    ``SPHNN_PROCESS_ID`` environment variables. Returns
    ``(process_index, process_count)``. Must run before any other JAX call."""
    import jax

    coordinator = coordinator or os.environ.get(ENV[0])
    num_processes = num_processes if num_processes is not None else os.environ.get(ENV[1])
    process_id = process_id if process_id is not None else os.environ.get(ENV[2])
    missing = [name for name, v in zip(ENV, (coordinator, num_processes, process_id), strict=True)
               if v is None]
    if missing:
        raise ValueError(f"--distributed needs {', '.join(missing)} (the coordinator's "
                         "host:port, the number of processes and this process's id); see "
                         "docs/scale_out.md")
    try:
        num_processes, process_id = int(num_processes), int(process_id)
    except ValueError as err:
        raise ValueError(f"{ENV[1]} and {ENV[2]} must be integers, got {num_processes!r} and "
                         f"{process_id!r}") from err
    if not 0 <= process_id < num_processes:
        raise ValueError(f"{ENV[2]} must lie in [0, {num_processes}), got {process_id}")
    if jax.config.jax_platforms in (None, "", "cpu") or "cpu" in str(jax.config.jax_platforms):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id)
    return jax.process_index(), jax.process_count()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(argv: list[str], n_processes: int = 2, *, timeout: float | None = None,
           env: dict | None = None, capture: bool = True) -> list[subprocess.CompletedProcess]:
    """Run ``argv`` as ``n_processes`` local processes of one ``jax.distributed``
    run (coordinator on ``127.0.0.1``, a free port), each with
    ``SPHNN_COORDINATOR``, ``SPHNN_NUM_PROCESSES`` and ``SPHNN_PROCESS_ID``
    set; waits (at most ``timeout`` seconds, then kills them all) and returns
    their completed processes, process 0 first."""
    address = f"127.0.0.1:{free_port()}"
    procs = []
    for i in range(n_processes):
        e = {**os.environ, **(env or {}), ENV[0]: address, ENV[1]: str(n_processes),
             ENV[2]: str(i)}
        procs.append(subprocess.Popen(argv, env=e, text=True,
                                      stdout=subprocess.PIPE if capture else None,
                                      stderr=subprocess.PIPE if capture else None))
    done = []
    try:
        for p in procs:
            out, err = p.communicate(timeout=timeout)
            done.append(subprocess.CompletedProcess(argv, p.returncode, out, err))
    except subprocess.TimeoutExpired:
        for p in procs:
            p.kill()
        raise
    return done


def main(args: list[str] | None = None) -> int:
    """``python -m sphnn.distributed [-n N] -- COMMAND ...``"""
    args = list(sys.argv[1:] if args is None else args)
    n = 2
    if args[:1] == ["-n"]:
        n, args = int(args[1]), args[2:]
    if args[:1] == ["--"]:
        args = args[1:]
    if not args:
        print("usage: python -m sphnn.distributed [-n N] -- COMMAND ...", file=sys.stderr)
        return 2
    results = launch(args, n, capture=False)
    return max(abs(r.returncode) for r in results)


if __name__ == "__main__":
    raise SystemExit(main())
