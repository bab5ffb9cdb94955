"""Control-tuning benchmark (issue 10): CMA-ES (evosax) against gradient-based tuning
through ``sphnn.solve`` on the same fitness, fitness reached against wall time.

The fitness is the ``control`` experiment's: the ball-and-beam's LQR gains scaled by
``e^θ`` (4 parameters), ``F(θ) = mean over σ ∈ {0, 0.003, 0.006, 0.009} of
E[∫₀⁸ 10r² + θ² + 0.1|p|² + 0.1u² dt + off-beam penalty]`` on 64 common paths per
level (initial balls ``r₀ ~ U[−0.3, 0.3]``), Euler–Maruyama ``dt = 0.01``. Both start
from the LQR (``θ = 0``). CMA-ES: population 16, every generation one ``vmap`` of
``solve`` over the population. Gradient: Adam (learning rate 0.1) on ``∇F`` by
reverse mode through ``solve`` (checkpointed adjoint). Both tuned controllers are
re-scored on a held-out fitness (other paths and increments) to show that neither
fits the common random numbers.

    .venv/bin/python benchmarks/bench_control.py            # ~3 min on 2 cores
    .venv/bin/python benchmarks/bench_control.py --quick    # smoke test, writes nothing
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmark_doc import cpu_name, write_section  # noqa: E402
from sphnn import control, systems  # noqa: E402
from sphnn.control import plots as cplots  # noqa: E402
from sphnn.control.run import initial_states, noise_params  # noqa: E402
from sphnn.control.tuning import expected_cost, scaled_gain, tune_cmaes, tune_gradient  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "control.json"
FIGURE = HERE.parent / "docs" / "figures" / "control_tuning.png"
SECTION = "## Control tuning"
SIGMAS = (0.0, 0.003, 0.006, 0.009)


def fitness(key_x0, key_inc, paths):
    levels = [systems.get("ball_and_beam", **noise_params("ball_and_beam", s, {}))
              for s in SIGMAS]
    x0, _ = initial_states("ball_and_beam", {}, paths, key_x0, 0.3)
    penalty = lambda x: 1e3 * jax.nn.relu(jnp.abs(x[0]) - 0.5) ** 2
    return expected_cost(levels, x0, 8.0, 0.01, key=key_inc,
                         Q=jnp.diag(jnp.array([10.0, 1.0, 0.1, 0.1])), R=0.1, penalty=penalty,
                         save_every=10)


def time_to(hist, target):
    for t, f in zip(hist["wall_s"], hist["best"], strict=True):
        if f <= target:
            return t
    return None


def bench(generations: int, steps: int, paths: int, seed: int) -> dict:
    key = jax.random.key(seed)
    cost = fitness(jax.random.fold_in(key, 1), jax.random.fold_in(key, 2), paths)
    held_out = fitness(jax.random.fold_in(key, 3), jax.random.fold_in(key, 4), paths)
    start = scaled_gain(control.lqr(systems.get("ball_and_beam")))
    where = lambda c: c.theta
    cma, h_cma = tune_cmaes(cost, start, where, key=jax.random.fold_in(key, 5),
                            generations=generations, population=16)
    grad, h_grad = tune_gradient(cost, start, where, steps=steps, learning_rate=0.1)
    f0 = h_cma["best"][0]
    best = min(h_cma["best"][-1], h_grad["best"][-1])
    target = f0 - 0.99 * (f0 - best)  # 99 % of the best improvement either reached
    out = {}
    for name, ctrl, h in (("cmaes", cma, h_cma), ("gradient", grad, h_grad)):
        out[name] = {
            "final_fitness": h["best"][-1], "wall_s": h["wall_s"][-1],
            "compile_s": h["compile_s"], "evaluations": h["evaluations"][-1],
            "time_to_99pct_s": time_to(h, target),
            "held_out_fitness": float(held_out(ctrl)),
            "gain": np.asarray(ctrl.K).tolist(), "history": {k: h[k] for k in
                                                             ("wall_s", "best")},
        }
    out["lqr"] = {"fitness": f0, "held_out_fitness": float(held_out(start)),
                  "gain": np.asarray(start.K).tolist()}
    t_c, t_g = out["cmaes"]["time_to_99pct_s"], out["gradient"]["time_to_99pct_s"]
    out["ratio_time_to_99pct_gradient_over_cmaes"] = (t_g / t_c) if (t_c and t_g) else None
    out["setup"] = {"sigmas": list(SIGMAS), "paths_per_level": paths, "t": 8.0, "dt": 0.01,
                    "generations": generations, "population": 16, "adam_steps": steps,
                    "adam_learning_rate": 0.1, "parameters": 4}
    return out


def render(res: dict) -> str:
    r = res["result"]
    env = res["environment"]
    lines = [SECTION, "",
             "CMA-ES (evosax 0.3.2) against Adam on gradients through `sphnn.solve`, tuning the "
             "ball-and-beam's 4 LQR gains (scaled by e^θ) for the expected cost over σ ∈ "
             f"{list(SIGMAS)} ({r['setup']['paths_per_level']} common paths per level; "
             "`benchmarks/bench_control.py`). Wall times include compilation. "
             f"CPU: {env['cpu']}, {env['cores']} cores, load {env['load']:.1f} during the run.",
             "", "| tuner | final fitness | held-out fitness | wall [s] | compile [s] | "
             "evaluations | time to 99 % of the best gain [s] |", "|---|---|---|---|---|---|---|",
             f"| LQR (start) | {r['lqr']['fitness']:.5f} | {r['lqr']['held_out_fitness']:.5f} "
             "| – | – | – | – |"]
    for name, label in (("cmaes", "CMA-ES, population 16"), ("gradient", "Adam through solve")):
        m = r[name]
        t = "not reached" if m["time_to_99pct_s"] is None else f"{m['time_to_99pct_s']:.1f}"
        lines.append(f"| {label} | {m['final_fitness']:.5f} | {m['held_out_fitness']:.5f} | "
                     f"{m['wall_s']:.1f} | {m['compile_s']:.1f} | {m['evaluations']} | {t} |")
    ratio = r["ratio_time_to_99pct_gradient_over_cmaes"]
    lines += ["", "Ratio (time to 99 % of the best improvement, gradient / CMA-ES): "
              + ("n/a (one did not reach it)" if ratio is None else f"{ratio:.2f}") + ". "
              f"Final fitness, gradient / CMA-ES: "
              f"{r['gradient']['final_fitness'] / r['cmaes']['final_fitness']:.3f}. "
              "One CMA-ES generation costs 16 fitness evaluations in one `vmap`; one Adam step "
              "costs one evaluation and its reverse pass (and a longer compilation)."
              + (f" The machine was shared during this run (load {env['load']:.1f} on "
                 f"{env['cores']} cores): wall times are inflated unevenly and the time ratio "
                 "is not reliable to better than a factor of about 2; the fitness values are."
                 if env["load"] > 1.5 * env["cores"] else ""),
              "", "![fitness against wall time](figures/control_tuning.png)", ""]
    return "\n".join(lines)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description="sphnn control-tuning benchmark (issue 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="tiny budgets, writes nothing")
    p.add_argument("--render", action="store_true",
                   help="rewrite the docs section from benchmarks/results/control.json")
    args = p.parse_args(argv)
    if args.render:
        res = json.loads(RESULTS.read_text())
        write_section(SECTION, render(res))
        return res
    gens, steps, paths = (3, 3, 8) if args.quick else (30, 60, 64)
    res = {"environment": {"cpu": cpu_name(), "cores": os.cpu_count(),
                           "load": os.getloadavg()[0], "jax": jax.__version__,
                           "python": platform.python_version()},
           "result": bench(gens, steps, paths, args.seed)}
    print(render(res))
    if not args.quick:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(res, indent=2, default=float))
        cplots.tuning_history(FIGURE, {"CMA-ES (evosax)": res["result"]["cmaes"]["history"],
                                       "Adam through sphnn.solve":
                                       res["result"]["gradient"]["history"]},
                              title="ball-and-beam gain tuning: fitness against wall time")
        write_section(SECTION, render(res))
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
