"""The ``sphnn`` command line: a thin Typer shell over the library.

Errors a user can fix (unknown system, parameter, scheme; a file that exists)
are printed in one line with exit code 2, never as a traceback.
"""

from __future__ import annotations

import functools
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Stochastic port-Hamiltonian systems and port-Hamiltonian neural networks.")
console = Console(stderr=True)
out = Console()


def user_errors(fn):
    """Turn the library's clear errors into one red line and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from .simulate import SimulationError

        try:
            return fn(*args, **kwargs)
        except (ValueError, KeyError, FileExistsError, FileNotFoundError,
                SimulationError) as err:
            message = err.args[0] if err.args else str(err)
            console.print(f"[bold red]error:[/] {message}")
            raise typer.Exit(2) from None

    return wrapper


def parse_value(text: str):
    """``k=v`` values: int, float, bool, none, comma lists, else the text itself."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    if "," in text:
        return [parse_value(part) for part in text.split(",")]
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_settings(settings: list[str] | None) -> dict:
    params = {}
    for item in settings or []:
        if "=" not in item:
            raise ValueError(f"--set expects k=v, got {item!r}")
        k, v = item.split("=", 1)
        params[k.strip()] = parse_value(v)
    return params


@app.command()
def systems():
    """List the reference systems and their parameters."""
    from . import systems as registry

    table = Table(title="sphnn reference systems")
    table.add_column("name", style="bold")
    table.add_column("description")
    table.add_column("parameters (defaults)")
    for name, entry in registry.REGISTRY.items():
        params = ", ".join(f"{k}={v!r}" for k, v in registry.parameters(name).items())
        table.add_row(name, entry.summary, params)
    out.print(table)


@app.command()
@user_errors
def simulate(
    system: str = typer.Argument(..., help="a name from `sphnn systems`"),
    set_: list[str] = typer.Option(None, "--set", help="system parameter k=v (repeatable)"),
    paths: int = typer.Option(100, "--paths", help="number of paths"),
    t1: float = typer.Option(10.0, "--t1", help="final time"),
    dt: float = typer.Option(0.01, "--dt", help="time step"),
    scheme: str = typer.Option("euler_maruyama", "--scheme", help="integration scheme"),
    seed: int = typer.Option(0, "--seed", help="seed of the jax.random key"),
    save_every: int = typer.Option(1, "--save-every", help="keep every k-th state"),
    x0: str = typer.Option(None, "--x0", help="initial state, comma separated"),
    out_file: Path = typer.Option(..., "--out", help="output .npz file"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing output file"),
    x64: bool = typer.Option(False, "--x64", help="simulate in float64"),
):
    """Simulate a reference system and save the paths (.npz + JSON meta)."""
    import jax
    import jax.numpy as jnp

    from . import enable_x64
    from . import simulate as run
    from . import systems as registry
    from .schemes import get_scheme

    if x64:
        enable_x64(True)
    if out_file.exists() and not force:
        raise FileExistsError(f"{out_file} exists; pass --force to overwrite it")
    get_scheme(scheme)  # fail on an unknown scheme before building anything
    params = parse_settings(set_)
    sys = registry.get(system, **params)
    start = (jnp.asarray(parse_value(x0), dtype=float).reshape(-1) if x0 is not None
             else registry.initial_state(system, **params))
    traj = run(sys, start, t1, dt, key=jax.random.key(seed), n_paths=paths, scheme=scheme,
               save_every=save_every, progress=console.is_terminal, meta={"seed": seed})
    traj.save(out_file, overwrite=force)
    H = jax.vmap(jax.vmap(sys.hamiltonian))(traj.x)
    out.print(f"wrote {out_file}: {traj.n_paths} paths × {traj.n_times} times × "
              f"{traj.state_dim} states ({scheme}); E[H] {float(H[:, 0].mean()):.6g} → "
              f"{float(H[:, -1].mean()):.6g}")


@app.command()
@user_errors
def demo(
    out_dir: Path = typer.Option(Path("sphnn-demo"), "--out", help="output folder"),
    fast: bool = typer.Option(False, "--fast", help="the smallest setting (seconds, for tests)"),
    force: bool = typer.Option(False, "--force", help="replace an existing output folder"),
    seed: int = typer.Option(0, "--seed", help="seed of every jax.random key"),
):
    """Simulate a stochastic damped oscillator, print its energy ledger and
    passivity verdicts, learn a StochasticPHNN from its paths, compare it with
    the truth and write an HTML report."""
    from . import enable_x64
    from .demo import run_demo

    enable_x64(True)
    r = run_demo(out_dir, fast=fast, force=force, seed=seed)
    table = Table(title="E[H(X_t)]: Monte Carlo vs exact (second-moment ODE)")
    for col in ("t", "Monte Carlo", "± 1 s.e.", "exact"):
        table.add_column(col, justify="right")
    for row in r["rows"]:
        table.add_row(f"{row['t']:.1f}", f"{row['mc']:.5f}", f"{row['se']:.5f}",
                      f"{row['exact']:.5f}")
    out.print(table)
    ledger = Table(title="energy ledger at t = T (mean over paths)")
    for k in r["ledger"]:
        ledger.add_column(k, justify="right")
    ledger.add_row(*(f"{v:.4g}" for v in r["ledger"].values()))
    out.print(ledger)
    for kind, report in r["verdicts"].items():
        out.print(f"[bold]{kind}[/]: {report.verdict}")
    claims = Table(title="learned StochasticPHNN vs the truth")
    for col in ("check", "truth", "measured", "verdict"):
        claims.add_column(col)
    for c in r["claims"]:
        claims.add_row(c.claim, c.paper, c.measured, {True: "ok", False: "NO", None: "?"}[c.holds])
    out.print(claims)
    out.print(f"report: {r['index']} ({r['wall_time_s']:.0f} s)")


@app.command()
@user_errors
def reproduce(
    name: str = typer.Argument(..., help="mass-spring, undamped, arm, duffing, passivity, agents"
                               " or all"),
    quick: bool = typer.Option(False, "--quick", help="the quick profile (all under 15 min)"),
    out_dir: Path = typer.Option(Path("runs"), "--out", help="output folder"),
    force: bool = typer.Option(False, "--force", help="replace existing experiment folders"),
    seed: int = typer.Option(0, "--seed", help="seed of every jax.random key"),
    set_: list[str] = typer.Option(None, "--set", help="override a setting k=v (repeatable)"),
    x64: bool = typer.Option(True, "--x64/--x32", help="float64 (default) or float32"),
):
    """Reproduce the paper's experiments: figures, metrics, claims and reports."""
    from . import enable_x64
    from .experiments import reproduce as run

    enable_x64(x64)
    index = run(name, out_dir, quick=quick, force=force, seed=seed,
                overrides=parse_settings(set_), progress=console.is_terminal,
                log=lambda line: out.print(line))
    out.print(f"index: {index}")



@app.command()
@user_errors
def passivity(
    file: Path = typer.Argument(..., help="a trajectory .npz written by `sphnn simulate`"),
    kind: str = typer.Option("weak", "--kind", help="strong, weak, msp or discrete"),
    confidence: float = typer.Option(0.99, "--confidence", help="level of the Monte Carlo bands"),
    x64: bool = typer.Option(True, "--x64/--x32", help="analyse in float64 (default)"),
):
    """Check passivity of saved paths; prints a JSON verdict (system rebuilt from the meta)."""
    from . import enable_x64
    from .energy import check_passivity_file

    enable_x64(x64)
    report = check_passivity_file(file, kind=kind, confidence=confidence)
    print(report.to_json())

def _train_help() -> str:
    from .nn.cli_commands import defaults_help

    return ("Train a port-Hamiltonian network on data generated from a reference system "
            "(--system) or on your trajectories (--data .npz/.csv), evaluate it on test "
            "trajectories, and write OUT (checkpoint, history, metrics). Data defaults: "
            + defaults_help() + ".")


@app.command(help=_train_help())
@user_errors
def train(
    system: str = typer.Option(None, "--system", help="a name from `sphnn systems`"),
    set_: list[str] = typer.Option(None, "--set", help="system parameter k=v (repeatable)"),
    data: Path = typer.Option(None, "--data", help="your trajectories (.npz or .csv)"),
    model: str = typer.Option("phnn", "--model", help="phnn, sphnn, mlp or hnn"),
    loss: str = typer.Option("qp", "--loss", help="qp, dd (drift-diffusion), ver, rk4 or nll"),
    steps: int = typer.Option(2000, "--steps", help="optimiser steps"),
    seed: int = typer.Option(0, "--seed", help="seed for data, initialisation and batches"),
    out_dir: Path = typer.Option(..., "--out", help="output folder"),
    n_traj: int = typer.Option(None, "--n-traj", help="training+validation trajectories"),
    n_test: int = typer.Option(None, "--n-test", help="test trajectories"),
    t1: float = typer.Option(None, "--t1", help="final time of each trajectory"),
    dt: float = typer.Option(None, "--dt", help="sampling interval"),
    batch_size: int = typer.Option(256, "--batch-size", help="minibatch size"),
    lr: float = typer.Option(3e-3, "--lr", help="peak learning rate (cosine decay)"),
    width: int = typer.Option(64, "--width", help="hidden width of the networks"),
    lam: float = typer.Option(100.0, "--lam", help="λ of the drift-diffusion loss"),
    alpha: float = typer.Option(1e-5, "--alpha", help="α (ℓ1 on Σ) of the drift-diffusion loss"),
    lam_e: float = typer.Option(1.0, "--lam-e", help="λ_E of the VER loss"),
    centred: bool = typer.Option(False, "--centred", help="centred drift-diffusion variant"),
    coisotropic: bool = typer.Option(False, "--coisotropic", help="sphnn: project Σ"),
    x64: bool = typer.Option(False, "--x64", help="train in float64"),
    force: bool = typer.Option(False, "--force", help="overwrite a non-empty output folder"),
):
    from .nn.cli_commands import metrics_rows
    from .nn.cli_commands import train as run_train

    metrics = run_train(
        out=out_dir, system=system, settings=parse_settings(set_), data_file=data, model=model,
        loss=loss, steps=steps, seed=seed, n_traj=n_traj, n_test=n_test, t1=t1, dt=dt,
        batch_size=batch_size, lr=lr, width=width, lam=lam, alpha=alpha, lam_E=lam_e,
        centred=centred, coisotropic=coisotropic, x64=x64, overwrite=force,
        progress=console.is_terminal, log=console.print,
    )
    _metrics_table(f"test metrics ({out_dir})", metrics_rows(metrics))


@app.command()
@user_errors
def evaluate(directory: Path = typer.Argument(..., help="a folder written by `sphnn train`")):
    """Evaluate a trained model on its test trajectories and print the metrics table."""
    from .nn.cli_commands import evaluate_dir, metrics_rows
    from .nn.train import CheckpointError

    try:
        metrics = evaluate_dir(directory, log=console.print)
    except CheckpointError as err:
        raise ValueError(str(err)) from None
    _metrics_table(f"test metrics ({directory})", metrics_rows(metrics))


def _metrics_table(title, rows):
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in rows:
        table.add_row(name, value)
    out.print(table)


def main():  # pragma: no cover
    app()
