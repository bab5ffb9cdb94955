"""The ``sphnn`` command line: a thin Typer shell over the library.

Errors a user can fix (unknown system, parameter, scheme; a file that exists)
are printed in one line with exit code 2, never as a traceback.

One idea: the command line, each command a thin shell over a library call.
"""

from __future__ import annotations

import functools
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table


class AbstractBareFlags:
    """Flags shown without a value: Typer ≥ 0.29 prints ``<bool>`` beside every flag
    (``--force <bool>``), as if it took one."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        for p in params:
            if getattr(p, "is_flag", False):
                p.metavar = ""
        return params


class Command(AbstractBareFlags, typer.core.TyperCommand):
    """A ``sphnn`` command (its flags shown bare)."""


class _Group(AbstractBareFlags, typer.core.TyperGroup):
    """The ``sphnn`` group (its ``--help`` shown bare)."""


app = typer.Typer(add_completion=False, no_args_is_help=True, cls=_Group,
                  help="Stochastic port-Hamiltonian systems and port-Hamiltonian neural networks.")
console = Console(stderr=True)
out = Console()


def error_message(err: BaseException) -> str:
    """One line for an exception: ``OSError``s name the path and the reason (not
    ``17``), a ``UnicodeDecodeError`` says the file is not text (not ``utf-8``)."""
    if isinstance(err, UnicodeDecodeError):
        return (f"the input is not {err.encoding} text (byte {err.start}: "
                f"{err.reason}); expected a text file such as CSV or JSON")
    if isinstance(err, OSError) and err.strerror:
        where = f"{err.filename}: " if err.filename else ""
        return f"{where}{err.strerror}"
    if isinstance(err, KeyError) and err.args:
        return str(err.args[0])
    return str(err) or type(err).__name__


def user_errors(fn):
    """Turn every error into one red line, never a traceback: errors a user can
    fix (bad values, files, memory) exit with code 2, an interrupt with 130,
    anything unforeseen with 1 (``SPHNN_DEBUG=1`` shows its traceback)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        import os

        from .resources import RunTooLargeError
        from .simulate import SimulationError

        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort):
            raise
        except KeyboardInterrupt:
            console.print("[bold red]interrupted:[/] nothing was written or replaced")
            raise typer.Exit(130) from None
        except (ValueError, KeyError, TypeError, OSError, SimulationError, RunTooLargeError,
                MemoryError, OverflowError) as err:
            if os.environ.get("SPHNN_DEBUG") and isinstance(err, TypeError):
                raise
            console.print(f"[bold red]error:[/] {error_message(err)}")
            raise typer.Exit(2) from None
        except Exception as err:
            if os.environ.get("SPHNN_DEBUG"):
                raise
            text = error_message(err)
            if "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower():
                console.print("[bold red]error:[/] the device ran out of memory; use fewer "
                              "--paths, a larger --save-every or a smaller system")
                raise typer.Exit(2) from None
            console.print(f"[bold red]error:[/] {type(err).__name__}: {text.splitlines()[0]}"
                          " (unexpected; SPHNN_DEBUG=1 shows the traceback)")
            raise typer.Exit(1) from None

    return wrapper


def check_number(option: str, value, *, low=None, strict: bool = True, integer: bool = False):
    """Refuse a CLI number outside ``(low, ∞)`` (``[low, ∞)`` when not ``strict``),
    NaN or infinite, naming the option and what was expected."""
    import math

    if value is None:
        return value
    if not math.isfinite(value):
        raise ValueError(f"{option} must be a finite number, got {value}")
    if low is not None and (value <= low if strict else value < low):
        kind = "an integer" if integer else "a number"
        bound = f"> {low:g}" if strict else f"≥ {low:g}"
        raise ValueError(f"{option} must be {kind} {bound}, got {value}")
    return value


def check_settings(system: str, params: dict) -> dict:
    """``--set`` values of the right kind for ``system``: a number where the
    default is a number, ``true``/``false`` where it is a flag."""
    from . import systems as registry

    defaults = registry.parameters(system)
    for k, v in params.items():
        if k not in defaults:
            continue  # the registry names unknown keys with the known ones
        d = defaults[k]
        if isinstance(d, bool):
            if not isinstance(v, bool):
                raise ValueError(f"--set {k} expects true or false (default {d}), got {v!r}")
        elif isinstance(d, int | float) and isinstance(v, str):
            raise ValueError(f"--set {k} expects a number (default {d!r}), got {v!r}")
    return params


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


def parse_settings(settings: list[str] | None, *, flag: str = "--set") -> dict:
    params = {}
    for item in settings or []:
        if "=" not in item:
            raise ValueError(f"{flag} expects k=v, got {item!r}")
        k, v = item.split("=", 1)
        params[k.strip()] = parse_value(v)
    return params


@app.command(cls=Command)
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


def _scheme_names() -> str:
    from .schemes import SCHEMES

    return ", ".join(sorted(SCHEMES))


@app.command(cls=Command)
@user_errors
def simulate(
    system: str = typer.Argument(..., help="a name from `sphnn systems`"),
    set_: list[str] | None = typer.Option(None, "--set", help="system parameter k=v (repeatable)"),
    paths: int = typer.Option(100, "--paths", help="number of paths"),
    t1: float = typer.Option(10.0, "--t1", help="final time"),
    dt: float = typer.Option(0.01, "--dt", help="time step"),
    scheme: str = typer.Option("euler_maruyama", "--scheme", help="integration scheme: "
                               + _scheme_names()),
    seed: int = typer.Option(0, "--seed", help="seed of the jax.random key"),
    save_every: int = typer.Option(1, "--save-every", help="keep every k-th state"),
    x0: str | None = typer.Option(None, "--x0", help="initial state, comma separated"),
    out_file: Path = typer.Option(..., "--out", help="output file: .npz (paths + JSON meta, what "
                                  "`sphnn passivity` reads) or .csv (trajectory, t, q, p, ...)"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing output file"),
    x64: bool = typer.Option(False, "--x64", help="simulate in float64"),
    observe: str | None = typer.Option(
        None, "--observe", help="save running statistics (mean, var, "
        "se) instead of paths: built-ins H, x, moments, ledger, "
        "passivity, comma separated (memory O(chunk))"),
    chunk_size: int | None = typer.Option(
        None, "--chunk-size", help="paths per chunk with --observe"),
    distributed: bool = typer.Option(False, "--distributed", help="join a jax.distributed run "
                                     "(SPHNN_COORDINATOR, SPHNN_NUM_PROCESSES, SPHNN_PROCESS_ID;"
                                     " docs/scale_out.md); process 0 writes --out"),
):
    """Simulate a reference system and save the paths (.npz + JSON meta)."""
    if distributed:
        from .distributed import initialize

        initialize()
    import jax
    import jax.numpy as jnp

    from . import enable_x64
    from . import simulate as run
    from . import systems as registry
    from .outputs import check_output_file
    from .resources import check_run_memory, check_time_grid
    from .schemes import get_scheme

    if x64:
        enable_x64(True)
    check_output_file(out_file, force=force,
                      suffix=".csv" if out_file.suffix == ".csv" else ".npz")
    check_number("--paths", paths, low=1, strict=False, integer=True)
    check_number("--save-every", save_every, low=1, strict=False, integer=True)
    check_number("--t1", t1)
    check_number("--dt", dt, low=0)
    get_scheme(scheme)  # fail on an unknown scheme before building anything
    params = check_settings(system, parse_settings(set_))
    phs = registry.get(system, **params)
    start = (_parse_state(x0, phs.state_dim) if x0 is not None
             else registry.initial_state(system, **params))
    n_steps = check_time_grid(0.0, t1, dt, dtype=jnp.zeros(()).dtype)
    if observe is not None:
        from .streaming import chunking

        names = [v.strip() for v in observe.split(",") if v.strip()]
        chunk = chunking(paths, chunk_size)[0]
        check_run_memory(phs, chunk, n_steps, save_every=save_every, scheme=scheme)
        stats = run(phs, start, t1, dt, key=jax.random.key(seed), n_paths=paths, scheme=scheme,
                    save_every=save_every, progress=console.is_terminal, meta={"seed": seed},
                    observe=names, chunk_size=chunk_size)
        if jax.process_index() == 0:
            stats.save(out_file, overwrite=force)
            out.print(f"wrote {out_file}: statistics of {', '.join(names)} over {paths} paths "
                      f"× {len(stats.t)} times ({scheme}, {jax.device_count()} device(s))")
        return
    check_run_memory(phs, paths, n_steps, save_every=save_every, scheme=scheme)
    traj = run(phs, start, t1, dt, key=jax.random.key(seed), n_paths=paths, scheme=scheme,
               save_every=save_every, progress=console.is_terminal, meta={"seed": seed})
    if out_file.suffix == ".csv":  # a table for `sphnn train --data` and other tools
        traj.to_csv(out_file, overwrite=force)
    else:
        traj.save(out_file, overwrite=force)
    H = jax.vmap(jax.vmap(phs.hamiltonian))(traj.x)
    out.print(f"wrote {out_file}: {traj.n_paths} paths × {traj.n_times} times × "
              f"{traj.state_dim} states ({scheme}); E[H] {float(H[:, 0].mean()):.6g} → "
              f"{float(H[:, -1].mean()):.6g}")


def _parse_state(text: str, n: int):
    import jax.numpy as jnp
    import numpy as np

    value = parse_value(text)
    values = value if isinstance(value, list) else [value]
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        raise ValueError(f"--x0 expects {n} comma-separated numbers, got {text!r}")
    x = np.asarray(values, dtype=float)
    if x.shape != (n,) or not np.all(np.isfinite(x)):
        raise ValueError(f"--x0 expects {n} finite comma-separated numbers (the state "
                         f"dimension), got {text!r}")
    return jnp.asarray(x, dtype=jnp.zeros(()).dtype)


@app.command(cls=Command)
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


@app.command(cls=Command)
@user_errors
def reproduce(
    name: str = typer.Argument(..., help="mass-spring, undamped, arm, duffing, passivity, agents"
                               ", control, compositional or all"),
    quick: bool = typer.Option(False, "--quick", help="the quick profile (all under 15 min)"),
    out_dir: Path = typer.Option(Path("runs"), "--out", help="output folder"),
    force: bool = typer.Option(False, "--force", help="replace existing experiment folders"),
    seed: int = typer.Option(0, "--seed", help="seed of every jax.random key"),
    set_: list[str] | None = typer.Option(
        None, "--set", help="override a setting k=v (repeatable)"),
    x64: bool = typer.Option(True, "--x64/--x32", help="float64 (default) or float32"),
    ray: bool = typer.Option(False, "--ray", help="run the experiments as parallel Ray jobs "
                             "(the optional extra sphnn\\[ray]); same metrics as serially"),
    distributed: bool = typer.Option(False, "--distributed", help="join a jax.distributed run "
                                     "(docs/scale_out.md); process 0 writes the reports"),
):
    """Reproduce the paper's experiments: figures, metrics, claims and reports."""
    if distributed:
        from .distributed import initialize

        initialize()
    from . import enable_x64
    from .experiments import reproduce as run

    enable_x64(x64)
    if distributed:
        import jax

        if jax.process_index() != 0:  # one writer; the others lend their devices
            out_dir = out_dir.parent / f".{out_dir.name}.process{jax.process_index()}"
    index = run(name, out_dir, quick=quick, force=force, seed=seed,
                overrides=parse_settings(set_), progress=console.is_terminal,
                log=lambda line: out.print(line), backend="ray" if ray else "serial")
    out.print(f"index: {index}")



@app.command(cls=Command)
@user_errors
def passivity(
    file: Path = typer.Argument(..., help="a trajectory .npz written by `sphnn simulate`"),
    kind: str = typer.Option("weak", "--kind",
                             help="strong, weak, msp, discrete or msp-monotone"),
    confidence: float = typer.Option(0.99, "--confidence", help="level of the Monte Carlo bands"),
    x64: bool = typer.Option(True, "--x64/--x32", help="analyse in float64 (default)"),
):
    """Check passivity of saved paths; prints a JSON verdict (system rebuilt from the meta)."""
    from . import enable_x64
    from .saved import check_passivity_file

    enable_x64(x64)
    report = check_passivity_file(file, kind=kind, confidence=confidence)
    print(report.to_json())

def _names_help(kind: str) -> str:
    """The canonical names of one table of `sphnn.nn.registry` for ``--help``."""
    from .nn import registry

    table = {"model": registry.MODELS, "loss": registry.LOSSES}.get(kind)
    if table is None:
        return registry.PARTS[kind].help()
    offered = registry.TRAINABLE_MODELS if kind == "model" else registry.TRAIN_LOSSES
    return table.help(offered, describe=True)


def _train_help() -> str:
    from .nn.cli_commands import defaults_help
    from .nn.data import CSV_LAYOUT

    return ("Train a port-Hamiltonian network on data generated from a reference system "
            "(--system) or on your trajectories (--data .npz/.csv), evaluate it on test "
            "trajectories, and write OUT (checkpoint, history, metrics). Data defaults: "
            + defaults_help() + ".\n\nUnset --loss, --steps, --lam, --batch-size and --lr "
            "take the defaults of sphnn.nn.defaults: for --model stochastic-phnn the EKF "
            "transition likelihood (ekf: unbiased drift and ΣΣᵀ at coarse sampling), 4000 steps "
            "on batches of 4096; the paper's drift-diffusion loss is --loss dd (centred, λ = 1; "
            "the paper's uncentred form is --loss dd --no-centred --lam 100); otherwise qp, "
            "2000 steps on batches of 256; lr 3e-3.\n\n"
            "CSV layout (--data FILE.csv; .npz: arrays t (T,) or (N, T), x (N, T, n), "
            "optional dx, energy, u): " + CSV_LAYOUT)


@app.command(cls=Command, help=_train_help())
@user_errors
def train(
    system: str | None = typer.Option(None, "--system", help="a name from `sphnn systems`"),
    set_: list[str] | None = typer.Option(None, "--set", help="system parameter k=v (repeatable)"),
    data: Path | None = typer.Option(None, "--data", help="your trajectories (.npz or .csv)"),
    model: str = typer.Option("phnn", "--model", help=_names_help("model")),
    loss: str | None = typer.Option(None, "--loss", help=_names_help("loss")
                                    + " (default: ekf for stochastic-phnn, else qp)"),
    time_column: str | None = typer.Option(None, "--time-column", help="CSV: the time column "
                                           "(default: t or time)"),
    trajectory_column: str | None = typer.Option(None, "--trajectory-column",
                                                 help="CSV: the trajectory id column (default: "
                                                      "trajectory, traj, path, run or id)"),
    state_columns: str | None = typer.Option(
        None, "--state-columns",
        help="CSV: state columns, comma separated, in the order "
             "x = (q, p) (default: q, p / q1.., p1.. / x1..)"),
    input_columns: str | None = typer.Option(None, "--input-columns",
                                             help="CSV: input columns (default: u, u1..)"),
    ignore_columns: str | None = typer.Option(
        None, "--ignore-columns",
        help="CSV: columns to skip (others not recognised are "
             "refused)"),
    steps: int | None = typer.Option(None, "--steps", help="optimiser steps (default: 4000 for "
                                     "stochastic-phnn, else 2000)"),
    seed: int = typer.Option(0, "--seed", help="seed for data, initialisation and batches"),
    out_dir: Path = typer.Option(..., "--out", help="output folder"),
    n_traj: int | None = typer.Option(None, "--n-traj", help="training+validation trajectories"),
    n_test: int | None = typer.Option(None, "--n-test", help="test trajectories"),
    t1: float | None = typer.Option(None, "--t1", help="final time of each trajectory"),
    dt: float | None = typer.Option(None, "--dt", help="sampling interval"),
    batch_size: int | None = typer.Option(
        None, "--batch-size",
        help="minibatch size (default: 4096 stochastic, 256 else)"),
    lr: float | None = typer.Option(None, "--lr", help="peak learning rate (cosine decay) "
                                    "(default: 3e-3)"),
    width: int = typer.Option(64, "--width", help="hidden width of the networks"),
    lam: float | None = typer.Option(None, "--lam", help="λ of the drift-diffusion loss "
                                     "(default: 1 centred, 100 uncentred)"),
    alpha: float = typer.Option(1e-5, "--alpha", help="α (ℓ1 on Σ) of the drift-diffusion loss"),
    lam_e: float = typer.Option(1.0, "--lam-e", help="λ_E of the VER loss"),
    centred: bool = typer.Option(True, "--centred/--no-centred",
                                 help="centred (unbiased) drift-diffusion loss, or the paper's"),
    dissipation: str | None = typer.Option(
        None, "--dissipation",
        help="stochastic-phnn: R on the momenta only (momenta; the "
             "default for x = (q, p)), any PSD R (full; the default "
             "for odd n) or none"),
    separable: bool = typer.Option(False, "--separable/--no-separable",
                                   help="H = T(p) + V(q)"),
    kinetic: str = typer.Option("quadratic", "--kinetic",
                                help="with --separable: T(p) = ½pᵀM⁻¹p (quadratic) or learned"),
    mass: float | None = typer.Option(None, "--mass", help="known mass M (implies --separable, "
                                      "quadratic kinetic energy)"),
    coisotropic: bool = typer.Option(False, "--coisotropic/--no-coisotropic",
                                     help="stochastic-phnn: project Σ (passive by construction)"),
    x64: bool = typer.Option(False, "--x64/--x32", help="train in float64 or float32"),
    force: bool = typer.Option(False, "--force", help="overwrite a non-empty output folder"),
    inputs: str | None = typer.Option(
        None, "--inputs", help="learn a part with an input port from "
        "the recorded inputs u: default (G = [0; I]), learned, or a JSON "
        "matrix G; with --system the data are multisine-excited"),
    port_mask: str | None = typer.Option(
        None, "--port-mask", help="with --inputs: a JSON 0/1 matrix "
        "of the learned entries of G, the others known from --inputs "
        "(e.g. --inputs default --port-mask '[[0], [1]]')"),
    forcing: bool | None = typer.Option(
        None, "--forcing/--no-forcing",
        help="learn an external force F(t) on the momenta (default: "
             "on for a --system with a forcing, off for --data)"),
    forcing_width: int | None = typer.Option(None, "--forcing-width",
                                             help="phnn: hidden width of the force network (32)"),
    depth: int = typer.Option(2, "--depth", help="hidden layers of the networks"),
    activation: str | None = typer.Option(
        None, "--activation",
        help="tanh (default), softplus, sin or silu (smooth only)"),
    damping: str | None = typer.Option(None, "--damping", help="phnn: the damping N: "
                                       + _names_help("damping") + " or none (default dissipative)"),
    init_damping: float | None = typer.Option(None, "--init-damping",
                                              help="initial damping scale (0.1)"),
    structure: str | None = typer.Option(None, "--structure", help="stochastic-phnn: J "
                                         + _names_help("structure") + " (default canonical)"),
    diffusion: str | None = typer.Option(None, "--diffusion", help="stochastic-phnn: Σ "
                                         + _names_help("noise") + " (default diagonal)"),
    noise_dim: int | None = typer.Option(
        None, "--noise-dim",
        help="stochastic-phnn with --diffusion full: noise columns"),
    state_noise: bool | None = typer.Option(
        None, "--state-noise/--constant-noise",
        help="stochastic-phnn: Σ(x) a network of x, or constant"),
    convention: str | None = typer.Option(
        None, "--convention", help="stochastic-phnn: read Σ in the "
        "ito or stratonovich sense (default ito; stratonovich with "
        "--coisotropic)"),
    init_noise: float | None = typer.Option(None, "--init-noise", help="stochastic-phnn: initial Σ "
                                            "scale (0.1)"),
    period: float | None = typer.Option(None, "--period", help="ver: rollout window of L_VER "
                                        "(default: one period of the system, 2π for --data)"),
    loss_option: list[str] | None = typer.Option(
        None, "--loss-option", help="any option k=v of the "
        "loss (repeatable), e.g. --loss rollout --loss-option "
        "substeps=8, --loss ver --loss-option n_rollouts=8"),
):
    from .nn.cli_commands import metrics_rows
    from .nn.cli_commands import train as run_train

    for option, value, low, strict in (("--steps", steps, 1, False),
                                       ("--batch-size", batch_size, 1, False),
                                       ("--width", width, 1, False),
                                       ("--n-traj", n_traj, 1, False),
                                       ("--n-test", n_test, 1, False),
                                       ("--t1", t1, 0, True), ("--dt", dt, 0, True),
                                       ("--lr", lr, 0, True), ("--lam", lam, 0, False),
                                       ("--alpha", alpha, 0, False),
                                       ("--lam-e", lam_e, 0, False),
                                       ("--mass", mass, 0, True),
                                       ("--depth", depth, 0, False),
                                       ("--forcing-width", forcing_width, 1, False),
                                       ("--noise-dim", noise_dim, 1, False),
                                       ("--init-noise", init_noise, 0, True),
                                       ("--init-damping", init_damping, 0, True),
                                       ("--period", period, 0, True)):
        check_number(option, value, low=low, strict=strict, integer=isinstance(value, int))
    settings = parse_settings(set_)
    if system is not None:
        check_settings(system, settings)
    metrics = run_train(
        out=out_dir, system=system, settings=settings, data_file=data,
        columns=_columns(time_column, trajectory_column, state_columns, input_columns,
                         ignore_columns), model=model,
        loss=loss, steps=steps, seed=seed, n_traj=n_traj, n_test=n_test, t1=t1, dt=dt,
        batch_size=batch_size, lr=lr, width=width, lam=lam, alpha=alpha, lam_E=lam_e,
        centred=centred, coisotropic=coisotropic, dissipation=dissipation, separable=separable,
        kinetic=kinetic, mass=mass, x64=x64, overwrite=force, inputs=inputs,
        port_mask=port_mask, progress=console.is_terminal, log=console.print,
        depth=depth, forcing=forcing, period=period,
        loss_options=parse_settings(loss_option, flag="--loss-option"),
        options=dict(activation=activation, damping=damping, init_damping=init_damping,
                     force_width=forcing_width, J=structure, diffusion=diffusion,
                     noise_dim=noise_dim, state_dependent_noise=state_noise,
                     convention=convention, init_noise=init_noise),
    )
    _metrics_table(f"test metrics ({out_dir})", metrics_rows(metrics))


@app.command(cls=Command)
@user_errors
def evaluate(
    directory: Path = typer.Argument(..., help="a folder written by `sphnn train`"),
    data: Path | None = typer.Option(
        None, "--data", help="evaluate on your trajectories (.npz/.csv) "
        "instead of the run's test.npz"),
    seed: int | None = typer.Option(
        None, "--seed", help="key of the stochastic rollouts (default: the "
        "run's, which reproduces train's numbers)"),
    reference: str | None = typer.Option(None, "--reference", help="the true system (a name from "
                                         "`sphnn systems`) to compare σ, drift and energy with"),
    set_: list[str] | None = typer.Option(None, "--set", help="parameter k=v of --reference"),
    time_column: str | None = typer.Option(None, "--time-column", help="CSV: the time column"),
    trajectory_column: str | None = typer.Option(None, "--trajectory-column",
                                                 help="CSV: the trajectory id column"),
    state_columns: str | None = typer.Option(None, "--state-columns", help="CSV: state columns"),
    input_columns: str | None = typer.Option(None, "--input-columns", help="CSV: input columns"),
    ignore_columns: str | None = typer.Option(
        None, "--ignore-columns", help="CSV: columns to skip"),
    out_file: Path | None = typer.Option(
        None, "--out", help="also write the metrics to this .json"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing --out file"),
):
    """Evaluate a trained model (on its test trajectories by default: the numbers
    `sphnn train` printed) and print the metrics table."""
    from .nn.cli_commands import evaluate_dir, metrics_rows
    from .nn.train import CheckpointError

    settings = parse_settings(set_)
    if reference is not None:
        check_settings(reference, settings)
    try:
        metrics = evaluate_dir(directory, data_file=data, seed=seed, reference=reference,
                               settings=settings,
                               columns=_columns(time_column, trajectory_column, state_columns,
                                                input_columns, ignore_columns),
                               out_file=out_file, overwrite=force, log=console.print)
    except CheckpointError as err:
        raise ValueError(str(err)) from None
    _metrics_table(f"test metrics ({directory})", metrics_rows(metrics))


def _columns(time_column, trajectory_column, state_columns, input_columns,
             ignore_columns) -> dict:
    """The CSV column options as keyword arguments of ``load_trajectories``."""
    split = lambda text: None if text is None else [c.strip() for c in text.split(",") if c]
    out = {"time_column": time_column, "trajectory_column": trajectory_column,
           "state_columns": split(state_columns), "input_columns": split(input_columns),
           "ignore_columns": split(ignore_columns)}
    return {k: v for k, v in out.items() if v is not None}


def _metrics_table(title, rows):
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in rows:
        table.add_row(name, value)
    out.print(table)


from .cli_control import register as _register_control  # noqa: E402

_register_control(app, user_errors, parse_settings, console, out, Command)


def main():  # pragma: no cover
    app()
