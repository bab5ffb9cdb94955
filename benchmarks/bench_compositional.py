"""Networks of learned parts (issue 11): what composition costs and saves.

One noisy damped oscillator with a force port is learned as a
``sphnn.nn.PortedPHNN`` (the ``compositional`` experiment's part model and
data: 64 multisine-excited trajectories, t ∈ [0, 20], Δt = 0.02), then

* **simulation** of a ring of ``N`` learned parts joined by springs
  (``nn.spring_network``, κ = 0.5; matrix-free beyond 64 states), stochastic
  Heun, ``--paths`` paths × ``--steps`` steps, dt = 0.01, against two peers
  at the same paths, steps and increments:

  - *hand-written learned ring*: the same learned part, its drift, output and
    noise ``jax.vmap``-ed over the parts and the springs written with
    ``jnp.roll``, in a plain ``lax.scan`` Heun loop (no ``PHS``, no
    interconnection): the fastest way to write this network by hand in JAX,
    hence the price of the general construction. Same increments, so the
    states must agree to rounding;
  - *hand-written true ring*: the true linear parts written by hand the same
    way (the cost of the network itself, without any network in the drift);
  - *monolithic*: an ``MLPField`` of the whole ``3N`` state (the monolithic
    route's model; its cost grows with ``N``).

* **training** cost per optimiser step (batch 512 transitions) of the
  composed route (the part model, on single-part data: independent of ``N``)
  and of the monolithic route (``MLPField`` and ``StochasticPHNN`` of the
  whole ``3N`` state, on ring-``N`` data with the same trajectories), from
  the time of ``--train-steps`` steps after a compiling call.

Results go to ``benchmarks/results/compositional.json`` and the section
"## Compositional learning" of ``docs/benchmarks.md``.

    .venv/bin/python benchmarks/bench_compositional.py           # full run
    .venv/bin/python benchmarks/bench_compositional.py --quick   # smoke test (writes nothing)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import sphnn
from benchmark_doc import DOC, cpu_name, write_section
from sphnn import nn
from sphnn.experiments.compositional import network_initial, oscillator

HERE = Path(__file__).resolve().parent
SECTION = "## Compositional learning"
KAPPA = 0.5


def part_model(key, width=16):
    return nn.PortedPHNN(2, width=width, hamiltonian=nn.Separable("quadratic"), key=key,
                         R_mask=[[0, 0], [0, 1]], noise_mask=[[0, 0], [0, 1]])


def hand_ring(drift, output, noise, N: int, M: int):
    """Heun step of a ring of ``N`` one-port parts (``drift(x, u)``, ``output(x)``,
    ``noise(x) (2, M)``) with springs ``κQ²/2``, written by hand with ``jnp.roll``."""

    def f(z):
        xs, Q = z[: 2 * N].reshape(N, 2), z[2 * N:]
        u = KAPPA * (Q - jnp.roll(Q, 1))
        y = jax.vmap(output)(xs)
        fx = jax.vmap(drift)(xs, u)
        return jnp.concatenate([fx.ravel(), jnp.roll(y, -1) - y])

    def g(z, dW):
        xs = z[: 2 * N].reshape(N, 2)
        gx = jnp.einsum("nij,nj->ni", jax.vmap(noise)(xs), dW.reshape(N, M))
        return jnp.concatenate([gx.ravel(), jnp.zeros(N, z.dtype)])

    def step(z, dW, h):
        f0, g0 = f(z), g(z, dW)
        zp = z + f0 * h + g0
        return z + 0.5 * (f0 + f(zp)) * h + 0.5 * (g0 + g(zp, dW))

    return step


def run_hand(step, x0, dW, h):
    @jax.jit
    def go(x0, dW):
        def body(z, w):
            z = jax.vmap(lambda a, b: step(a, b, h))(z, w)
            return z, None

        z, _ = jax.lax.scan(body, jnp.broadcast_to(x0, (dW.shape[0], x0.shape[0])),
                            jnp.swapaxes(dW, 0, 1))
        return z

    return lambda: go(x0, dW)


def timed(fn, rounds):
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    walls = []
    for _ in range(rounds):
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t)
    return first, min(walls), out


def train_part(args):
    data = nn.generate(oscillator(), 64, 20.0, 0.02, key=jax.random.key(0), substeps=2,
                       scheme="heun", excitation=nn.Multisine(rms=1.0, f_min=0.02, f_max=0.5))
    res = nn.fit(part_model(jax.random.key(1)), data, nn.transition_loss(1.0),
                 steps=args.part_steps, batch_size=512, lr=3e-3, progress=False)
    return res, data


def step_time(model, data, loss, steps, batch):
    """Seconds per optimiser step: the second of two chunks of ``steps`` steps
    (the first one compiles), from the fit's own clock."""
    res = nn.fit(model, data, loss, steps=2 * steps, batch_size=batch, progress=False,
                 eval_every=steps)
    return (res.history["time"][1] - res.history["time"][0]) / steps


def bench_simulation(args, part):
    learned = part.as_system()
    true = oscillator()
    rows = []
    h = 0.01
    for N in args.sizes:
        sys_c = nn.spring_network(learned, N, stiffness=KAPPA)
        x0 = network_initial(N)
        M = learned.noise_dim  # noise columns per part (the composite's are part-major)
        dW = jnp.sqrt(h) * jax.random.normal(jax.random.key(N), (args.paths, args.steps, N * M))

        def composed(sys_c=sys_c, x0=x0, dW=dW):
            return sphnn.simulate(sys_c, x0, args.steps * h, h, scheme="heun", increments=dW,
                                  n_paths=args.paths, save_every=args.steps,
                                  keep_increments=False, progress=False).x[:, -1]

        hand_l = run_hand(hand_ring(lambda x, u: part.drift(0.0, x, u[None]), lambda x:
                                    part.output(x)[0], lambda x: part.diffusion(0.0, x), N, M),
                          x0, dW, h)
        sig = jnp.zeros((2, M)).at[1, M - 1].set(0.3)
        hand_t = run_hand(hand_ring(lambda x, u: true.drift(0.0, x, u[None]), lambda x: x[1],
                                    lambda x, sig=sig: sig, N, M), x0, dW, h)
        row = {"N": N, "n": sys_c.state_dim, "operators": type(sys_c.J).__name__}
        for label, fn in (("composed", composed), ("hand_learned", hand_l),
                          ("hand_true", hand_t)):
            first, best, out = timed(fn, args.rounds)
            row[label] = {"best_s": best, "first_s": first,
                          "ns_per_path_state_step": 1e9 * best / (args.paths * args.steps
                                                                   * sys_c.state_dim)}
            row[f"{label}_x"] = np.asarray(out)
        row["max_abs_difference_composed_vs_hand"] = float(np.max(np.abs(
            row.pop("composed_x") - row.pop("hand_learned_x"))))
        row.pop("hand_true_x")
        best = {k: row[k]["best_s"] for k in ("composed", "hand_learned", "hand_true")}
        row["composed_over_hand_learned"] = best["composed"] / best["hand_learned"]
        row["composed_over_hand_true"] = best["composed"] / best["hand_true"]
        if N in args.mono_sizes:
            mono = nn.MLPField(3 * N, width=16, key=jax.random.key(2)).as_system()
            run_m = lambda mono=mono, x0=x0: sphnn.simulate(  # noqa: E731
                mono, jnp.broadcast_to(x0, (args.paths, x0.shape[0])), args.steps * h, h,
                scheme="rk4", save_every=args.steps, progress=False).x[:, -1]
            first, best, _ = timed(run_m, args.rounds)
            row["monolithic_mlp_ode"] = {"best_s": best, "first_s": first}
        rows.append(row)
        print(f"N={N:>6}: composed {row['composed']['best_s']:.3f} s, hand-written learned "
              f"{row['hand_learned']['best_s']:.3f} s (×{row['composed_over_hand_learned']:.2f}),"
              f" hand-written true {row['hand_true']['best_s']:.3f} s "
              f"(×{row['composed_over_hand_true']:.2f}); max |Δx| "
              f"{row['max_abs_difference_composed_vs_hand']:.1e}", flush=True)
    return rows


def bench_training(args, data_part):
    out = {"batch": 512, "steps_timed": args.train_steps}
    out["composed_part_s_per_step"] = step_time(part_model(jax.random.key(3)), data_part,
                                                nn.transition_loss(1.0), args.train_steps, 512)
    ring = {}
    for N in args.mono_sizes:
        net = nn.spring_network(oscillator(), N, stiffness=KAPPA)
        lo = np.concatenate([np.tile([-1.0, -1.0], N), np.full(N, -0.5)])
        data = nn.generate(net, 16, 4.0, 0.02, key=jax.random.key(4), substeps=2,
                           scheme="heun", x0=nn.uniform(jnp.asarray(lo), -jnp.asarray(lo)))
        ring[N] = {
            "monolithic_mlp_s_per_step": step_time(nn.MLPField(3 * N, width=16,
                                                               key=jax.random.key(5)),
                                                   data, nn.transition_loss(0.0),
                                                   args.train_steps, 512),
            "monolithic_phnn_s_per_step": step_time(
                nn.StochasticPHNN(3 * N, width=16, J="learned", key=jax.random.key(6)), data,
                nn.transition_loss(0.0), args.train_steps, 512),
        }
        print(f"train N={N}: part {out['composed_part_s_per_step'] * 1e3:.2f} ms/step, "
              f"monolithic MLP {ring[N]['monolithic_mlp_s_per_step'] * 1e3:.2f} ms/step, "
              f"pHNN {ring[N]['monolithic_phnn_s_per_step'] * 1e3:.2f} ms/step", flush=True)
    out["monolithic"] = {str(k): v for k, v in ring.items()}
    return out


def machine_info() -> dict:
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "jax": jax.__version__,
            "jax_backend": jax.default_backend(), "sphnn": sphnn.__version__,
            "dtype": str(np.dtype(jnp.zeros(()).dtype)),
            "loadavg_start": list(os.getloadavg())}


def markdown(res: dict) -> str:
    a, m = res["args"], res["machine"]
    lines = [
        SECTION, "",
        f"A ring of N learned oscillators (a `PortedPHNN` part, {res['part']['n_params']} "
        f"parameters, trained {res['part']['steps']} steps on 64 excited single-part "
        f"trajectories in {res['part']['fit_s']:.1f} s) joined by springs "
        f"(`nn.spring_network`), stochastic Heun, {a['paths']} paths × {a['steps']} steps, "
        f"dt = 0.01, same increments for every column, best of {a['rounds']} "
        f"(`benchmarks/bench_compositional.py`); {m['dtype']}, {m['cores']} CPU cores "
        f"({m['cpu']}), load average at start {m['loadavg_start'][0]:.1f}, at end "
        f"{res['loadavg_end'][0]:.1f}. Peers: the same learned part in a hand-written "
        f"`lax.scan` Heun loop (`vmap` over parts, `jnp.roll` springs; no `PHS`, no "
        f"`interconnect`), and the true linear parts written the same way.", "",
        "| N | n | operators | composed (s) | hand-written learned (s) | ratio | "
        "hand-written true (s) | ratio | max \\|Δx\\| composed vs hand |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res["simulation"]:
        lines.append(
            f"| {r['N']} | {r['n']} | {r['operators']} | {r['composed']['best_s']:.3f} | "
            f"{r['hand_learned']['best_s']:.3f} | {r['composed_over_hand_learned']:.2f} | "
            f"{r['hand_true']['best_s']:.3f} | {r['composed_over_hand_true']:.2f} | "
            f"{r['max_abs_difference_composed_vs_hand']:.1e} |")
    tr = res["training"]
    lines += ["", f"Training cost per optimiser step (batch {tr['batch']} transitions, "
              f"transition loss, mean of {tr['steps_timed']} steps after a compiling chunk): the "
              f"composed route fits one part, {tr['composed_part_s_per_step'] * 1e3:.2f} ms/step "
              f"whatever N; the monolithic route fits the whole 3N state:", "",
              "| N | monolithic MLP (ms/step) | ×part | monolithic pHNN (ms/step) | ×part |",
              "|---:|---:|---:|---:|---:|"]
    base = tr["composed_part_s_per_step"]
    for N, v in tr["monolithic"].items():
        lines.append(f"| {N} | {v['monolithic_mlp_s_per_step'] * 1e3:.2f} | "
                     f"{v['monolithic_mlp_s_per_step'] / base:.2f} | "
                     f"{v['monolithic_phnn_s_per_step'] * 1e3:.2f} | "
                     f"{v['monolithic_phnn_s_per_step'] / base:.2f} |")
    lines += ["", "A monolithic model has 3N inputs: it is trained for one N and cannot be "
              "applied to any other; the composed part is trained once and composed at every N "
              "in the table. Accuracy at equal data and time: `sphnn reproduce compositional` "
              "(docs/compositional.md)."]
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes; writes nothing")
    ap.add_argument("--paths", type=int, default=64)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--part-steps", type=int, default=300)
    ap.add_argument("--train-steps", type=int, default=100)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    args.sizes = [8, 100, 1000, 10_000]
    args.mono_sizes = [8, 100]
    if args.quick:
        args.paths, args.steps, args.rounds = 8, 50, 1
        args.part_steps, args.train_steps, args.sizes = 20, 5, [8, 100]
    machine = machine_info()
    fitted, data = train_part(args)
    part = fitted.model
    res = {"args": {k: v for k, v in vars(args).items()}, "machine": machine,
           "part": {"n_params": part.n_params(), "steps": args.part_steps,
                    "fit_s": fitted.train_time}}
    res["simulation"] = bench_simulation(args, part)
    res["training"] = bench_training(args, data)
    res["loadavg_end"] = list(os.getloadavg())
    if args.quick:
        print(markdown(res))
        return
    out = HERE / "results" / "compositional.json"
    out.write_text(json.dumps(res, indent=1))
    write_section(SECTION, markdown(res), DOC)
    print(f"wrote {out} and the section {SECTION!r} of {DOC}")


if __name__ == "__main__":
    main()
