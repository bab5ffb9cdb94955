# ruff: noqa: B008  (Typer declares options as defaults)
"""``sphnn control``: a thin Typer shell over `sphnn.control.run.run_control`."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer, user_errors, parse_settings, console, out, command) -> None:
    """Add the ``control`` command (of class ``command``) to ``app`` (called by
    `sphnn.cli`)."""

    @app.command(cls=command)
    @user_errors
    def control(
        system: str = typer.Argument(..., help="a name from `sphnn systems`"),
        controller: str = typer.Option(
            "lqr", "--controller",
            help="damping, ida, lqr, lqr_mu (LQR + stochastic compensation μ), nn "
                 "(neural gradient field) or cmaes (CMA-ES-tuned gains)"),
        set_: list[str] | None = typer.Option(
            None, "--set", help="k=v (repeatable): a system parameter, or a controller "
                                "setting (gain, k_d, q_star, q, r, rho, generations, "
                                "population, std_init, cmaes_r, train_paths, nn_steps, "
                                "nn_c, spread, "
                                "control_period)"),
        sigma: float = typer.Option(0.0, "--sigma", help="noise level (the system's sigma; "
                                    "ball_and_beam: also sigma_r unless --set gives it)"),
        paths: int = typer.Option(200, "--paths", help="Monte Carlo paths"),
        t1: float = typer.Option(10.0, "--t1", help="final time"),
        dt: float = typer.Option(0.01, "--dt", help="time step"),
        seed: int = typer.Option(0, "--seed", help="seed of every jax.random key"),
        out_dir: Path = typer.Option(..., "--out", help="output folder"),
        force: bool = typer.Option(False, "--force", help="overwrite a non-empty folder"),
        x64: bool = typer.Option(True, "--x64/--x32", help="float64 (default) or float32"),
    ):
        """Design a controller, simulate the noisy closed loop, verify E V(X_t) against
        the fitted bound e^(−ct)E V₀ + d/c and write config.json, metrics.json, figures."""
        from . import enable_x64
        from . import systems as registry
        from .control.run import CONTROLLERS, run_control

        enable_x64(x64)
        if controller not in CONTROLLERS:
            raise ValueError(f"unknown --controller {controller!r}; expected one of "
                             f"{list(CONTROLLERS)}")
        settings = parse_settings(set_)
        known = registry.parameters(system)
        params = {k: v for k, v in settings.items() if k in known}
        ctrl_settings = {k: v for k, v in settings.items() if k not in known}
        metrics = run_control(system, controller, params=params, settings=ctrl_settings,
                              sigma=sigma, paths=paths, t1=t1, dt=dt, seed=seed, out=out_dir,
                              force=force, log=console.print if console.is_terminal else None)
        for k in ("success_rate", "expected_V_final", "expected_V_bound", "c", "d",
                  "control_effort"):
            out.print(f"{k}: {metrics[k]:.6g}")
        out.print(metrics["lyapunov_verdict"])
        out.print(f"wrote {out_dir}/config.json, metrics.json, figures/")
