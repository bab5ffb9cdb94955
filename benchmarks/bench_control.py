"""Control-tuning benchmark (issue 10): CMA-ES (evosax) against gradient-based tuning
through ``sphnn.solve`` on the same fitness, fitness reached against wall time.

The fitness is the ``control`` experiment's, ``F = mean over σ ∈ {0, 0.003, 0.006, 0.01}
of E[∫₀⁸ 400r² + 100θ² + 0.1|p|² + 0.01u² dt + off-beam penalty]`` on 64 common paths
per level (initial balls ``r₀ ~ U[−0.3, 0.3]``), Euler–Maruyama ``dt = 0.01``, tuned
over two parameter sets, both starting from the LQR: (1) the 4 LQR gains scaled by
``e^θ``; (2) the 49 weights of a small network added to the LQR,
``u = u_LQR + 0.5·[N_θ(z) − N_θ(0)]`` (``tuning.network_feedback``, one hidden tanh
layer of 8, output layer starting at zero). CMA-ES: every generation one ``vmap`` of
``solve`` over the population. Gradient: Adam on ``∇F`` by reverse mode through
``solve`` (checkpointed adjoint). All tuned controllers are re-scored on a held-out
fitness (other paths and increments) to show that none fits the common random numbers.

    .venv/bin/python benchmarks/bench_control.py            # ~10 min on 2 cores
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
from jax.flatten_util import ravel_pytree  # noqa: E402

from benchmark_doc import cpu_name, write_section  # noqa: E402
from sphnn import control, systems  # noqa: E402
from sphnn.control import plots as cplots  # noqa: E402
from sphnn.control.run import initial_states, noise_params  # noqa: E402
from sphnn.control.tuning import (  # noqa: E402
    expected_cost,
    network_feedback,
    network_weights,
    scaled_gain,
    tune_cmaes,
    tune_gradient,
)

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "control.json"
FIGURE = HERE.parent / "docs" / "figures" / "control_tuning.png"
SECTION = "## Control tuning"
SIGMAS = (0.0, 0.003, 0.006, 0.01)
NET_WIDTH = 8  # one hidden tanh layer: (4 + 1)·8 + (8 + 1)·1 = 49 weights
X_SCALE = (0.3, 0.1, 0.02, 0.01)  # typical |r|, |θ|, |p_r|, |p_θ| of the transients
NET_GENERATIONS, NET_POPULATION, NET_STEPS, NET_LR = 40, 16, 40, 0.01


def fitness(key_x0, key_inc, paths):
    levels = [systems.get("ball_and_beam", **noise_params("ball_and_beam", s, {}))
              for s in SIGMAS]
    x0, _ = initial_states("ball_and_beam", {}, paths, key_x0, 0.3)
    penalty = lambda x: 1e3 * jax.nn.relu(jnp.abs(x[0]) - 0.5) ** 2
    return expected_cost(levels, x0, 8.0, 0.01, key=key_inc,
                         Q=jnp.diag(jnp.array([400.0, 100.0, 0.1, 0.1])), R=0.01, penalty=penalty,
                         save_every=10)


def time_to(hist, target):
    for t, f in zip(hist["wall_s"], hist["best"], strict=True):
        if f <= target:
            return t
    return None


def compare(cost, held_out, start, where, *, key, generations, steps, population,
            std_init, learning_rate) -> dict:
    """CMA-ES and Adam from the same start on the same fitness; both re-scored held out."""
    cma, h_cma = tune_cmaes(cost, start, where, key=key, generations=generations,
                            population=population, std_init=std_init)
    grad, h_grad = tune_gradient(cost, start, where, steps=steps, learning_rate=learning_rate)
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
            "history": {k: h[k] for k in ("wall_s", "best")},
        }
        if hasattr(ctrl, "K"):
            out[name]["gain"] = np.asarray(ctrl.K).tolist()
    out["lqr"] = {"fitness": f0, "held_out_fitness": float(held_out(start))}
    if hasattr(start, "K"):
        out["lqr"]["gain"] = np.asarray(start.K).tolist()
    t_c, t_g = out["cmaes"]["time_to_99pct_s"], out["gradient"]["time_to_99pct_s"]
    out["ratio_time_to_99pct_gradient_over_cmaes"] = (t_g / t_c) if (t_c and t_g) else None
    out["parameters"] = int(ravel_pytree(where(start))[0].size)
    out["setup"] = {"generations": generations, "population": population,
                    "std_init": std_init, "adam_steps": steps,
                    "adam_learning_rate": learning_rate}
    return out


def bench(budgets: dict, paths: int, seed: int) -> dict:
    key = jax.random.key(seed)
    cost = fitness(jax.random.fold_in(key, 1), jax.random.fold_in(key, 2), paths)
    held_out = fitness(jax.random.fold_in(key, 3), jax.random.fold_in(key, 4), paths)
    lqr = control.lqr(systems.get("ball_and_beam"))
    out = compare(cost, held_out, scaled_gain(lqr), lambda c: c.theta,
                  key=jax.random.fold_in(key, 5), **budgets["gains"])
    out["setup"].update(sigmas=list(SIGMAS), paths_per_level=paths, t=8.0, dt=0.01,
                        parameters=4)
    # a small network's weights: u = LQR + 0.5·[N_θ(z) − N_θ(0)], z = x / X_SCALE
    net = network_feedback(lqr, 4, 1, key=jax.random.fold_in(key, 6), width=NET_WIDTH,
                           x_scale=jnp.asarray(X_SCALE), u_scale=0.5)
    out["network"] = compare(cost, held_out, net, network_weights,
                             key=jax.random.fold_in(key, 7), **budgets["network"])
    out["network"]["setup"].update(width=NET_WIDTH, depth=1, x_scale=list(X_SCALE),
                                   u_scale=0.5)
    return out


def _rows(r: dict, label: str) -> list[str]:
    su = r["setup"]
    rows = [f"| {label}: start (LQR) | {r['lqr']['fitness']:.5f} | "
            f"{r['lqr']['held_out_fitness']:.5f} | – | – | – | – |"]
    for name, what in (("cmaes", f"CMA-ES, population {su['population']}"),
                       ("gradient", f"Adam (lr {su['adam_learning_rate']:g}) through solve")):
        m = r[name]
        t = "not reached" if m["time_to_99pct_s"] is None else f"{m['time_to_99pct_s']:.1f}"
        rows.append(f"| {label}: {what} | {m['final_fitness']:.5f} | "
                    f"{m['held_out_fitness']:.5f} | {m['wall_s']:.1f} | {m['compile_s']:.1f} | "
                    f"{m['evaluations']} | {t} |")
    return rows


def _best_at(history: dict, t: float) -> float:
    """The best fitness a tuner had reached by wall time ``t``."""
    return min([f for w, f in zip(history["wall_s"], history["best"], strict=True) if w <= t]
               or [history["best"][0]])


def _ratio_text(r: dict, label: str) -> str:
    ratio = r["ratio_time_to_99pct_gradient_over_cmaes"]
    t_eq = min(r["cmaes"]["wall_s"], r["gradient"]["wall_s"])
    return (f"{label}: time to 99 % of the best improvement, gradient / CMA-ES "
            + ("n/a (one did not reach it)" if ratio is None else f"{ratio:.2f}")
            + f"; final fitness, gradient / CMA-ES "
            f"{r['gradient']['final_fitness'] / r['cmaes']['final_fitness']:.3f}; at equal "
            f"wall time ({t_eq:.0f} s) CMA-ES {_best_at(r['cmaes']['history'], t_eq):.4f}, "
            f"Adam {_best_at(r['gradient']['history'], t_eq):.4f}.")


def render(res: dict) -> str:
    r = res["result"]
    env = res["environment"]
    net = r.get("network")
    lines = [SECTION, "",
             "CMA-ES (evosax 0.3.2) against Adam on gradients through `sphnn.solve` on the "
             "same Monte Carlo fitness: the ball-and-beam's expected cost over σ ∈ "
             f"{list(SIGMAS)} ({r['setup']['paths_per_level']} common paths per level, the "
             "same for every candidate; `benchmarks/bench_control.py`), both from the LQR. "
             "Two parameter sets: the 4 LQR gains scaled by e^θ, and the "
             + (f"{net['parameters']} weights of a small network added to the LQR "
                f"(`tuning.network_feedback`, one hidden tanh layer of {net['setup']['width']})"
                if net else "(network case not run)")
             + ". Held-out fitness: the tuned controllers re-scored on other paths and "
             "increments. Wall times include compilation. "
             f"CPU: {env['cpu']}, {env['cores']} cores, load {env['load']:.1f} at the start.",
             "", "| parameters: tuner | final fitness | held-out fitness | wall [s] | "
             "compile [s] | evaluations | time to 99 % of the best gain [s] |",
             "|---|---|---|---|---|---|---|"]
    lines += _rows(r, "4 gains")
    if net:
        lines += _rows(net, f"{net['parameters']} network weights")
    lines += ["", _ratio_text(r, "Gains") + (" " + _ratio_text(net, "Network") if net else "")
              + " One CMA-ES generation costs one population of fitness evaluations in one "
              "`vmap`; one Adam step costs one evaluation and its reverse pass (and a longer "
              "compilation)."
              + (f" The machine was shared during this run (load {env['load']:.1f} on "
                 f"{env['cores']} cores): wall times are inflated unevenly and the time ratios "
                 "are not reliable to better than a factor of about 2; the fitness values are."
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
    if args.quick:
        paths = 8
        budgets = {k: dict(generations=3, steps=3, population=8, std_init=s, learning_rate=lr)
                   for k, s, lr in (("gains", 0.3, 0.1), ("network", 0.1, 0.01))}
    else:
        paths = 64
        budgets = {"gains": dict(generations=40, steps=60, population=16, std_init=0.5,
                                 learning_rate=0.1),
                   "network": dict(generations=NET_GENERATIONS, steps=NET_STEPS,
                                   population=NET_POPULATION, std_init=0.1,
                                   learning_rate=NET_LR)}
    res = {"environment": {"cpu": cpu_name(), "cores": os.cpu_count(),
                           "load": os.getloadavg()[0], "jax": jax.__version__,
                           "python": platform.python_version()},
           "result": bench(budgets, paths, args.seed)}
    res["environment"]["load_end"] = os.getloadavg()[0]
    print(render(res))
    if not args.quick:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(res, indent=2, default=float))
        r = res["result"]
        cplots.tuning_history(FIGURE, {
            "4 gains: CMA-ES (evosax)": r["cmaes"]["history"],
            "4 gains: Adam through sphnn.solve": r["gradient"]["history"],
            f"{r['network']['parameters']} network weights: CMA-ES":
                r["network"]["cmaes"]["history"],
            f"{r['network']['parameters']} network weights: Adam":
                r["network"]["gradient"]["history"]},
            title="ball-and-beam tuning: fitness against wall time")
        write_section(SECTION, render(res))
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
