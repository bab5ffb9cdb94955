"""Bad and edge inputs (issue 15): every harmful case of the corpus has a regression
test, every unclear one a named error whose message names the parameter and what
was expected, and the README's command sequences run end to end."""

import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

import sphnn
from sphnn import nn
from sphnn.checks import probe_state as _probe_state
from sphnn.cli import app, error_message
from sphnn.outputs import MARKER, OutputError, staged_dir
from sphnn.resources import (
    RunTooLargeError,
    check_integer,
    check_run_arguments,
    check_run_memory,
    check_time_grid,
    estimate_run_memory,
)
from sphnn.systems import mass_spring
from sphnn.systems.forcing import parse_forcing
from sphnn.trajectory import Trajectory, TrajectoryFileError

runner = CliRunner()


def _cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    if res.exception is not None:  # only clean exits, never an escaped exception
        assert isinstance(res.exception, SystemExit), repr(res.exception)
    return res


def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _tiny_run(folder: Path) -> Path:
    """A folder as `sphnn train` writes it (marker included), without training."""
    with staged_dir(folder, force=True) as work:
        (work / "config.json").write_text('{"old": true}')
        (work / "model.eqx").write_bytes(b"old leaves")
    return folder


# ===================================================== harmful 1: --out/--force
def test_train_refuses_an_output_folder_holding_its_data(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    data = run / "data.npz"
    data.write_bytes(b"the user's only copy")
    res = _cli("train", "--data", data, "--out", run, "--force", "--steps", 1)
    assert res.exit_code == 2
    assert "--out" in res.output and "contains the run's input" in res.output
    assert data.read_bytes() == b"the user's only copy"


def test_a_failing_force_run_keeps_the_previous_good_run(tmp_path):
    run = _tiny_run(tmp_path / "run")
    before = _digest(run)
    res = _cli("train", "--system", "mass_spring", "--model", "nope", "--out", run, "--force")
    assert res.exit_code == 2 and "--model must be one of" in res.output
    assert _digest(run) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary left


def test_demo_force_failure_keeps_previous_demo(tmp_path, monkeypatch):
    import sphnn.demo as demo

    out = _tiny_run(tmp_path / "demo-out")
    before = _digest(out)

    def boom(*a, **k):
        raise RuntimeError("simulated crash inside the demo")

    monkeypatch.setattr(demo, "simulate", boom)
    with pytest.raises(RuntimeError, match="simulated crash"):
        demo.run_demo(out, fast=True, force=True)
    assert _digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo-out"]


def test_force_never_deletes_files_sphnn_did_not_write(tmp_path):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "thesis.tex").write_text("years of work")
    with pytest.raises(OutputError, match="holds files sphnn did not write.*thesis.tex"):
        with staged_dir(folder, force=True, known=("config.json",)):
            pass
    res = _cli("train", "--system", "mass_spring", "--out", folder, "--force")
    assert res.exit_code == 2 and "did not write" in res.output
    assert (folder / "thesis.tex").read_text() == "years of work"


def test_staged_dir_swaps_in_on_success_and_cleans_up_on_interrupt(tmp_path):
    out = _tiny_run(tmp_path / "run")
    with pytest.raises(KeyboardInterrupt):
        with staged_dir(out, force=True) as work:
            (work / "config.json").write_text("half")
            raise KeyboardInterrupt
    assert (out / "config.json").read_text() == '{"old": true}'
    with staged_dir(out, force=True) as work:
        (work / "config.json").write_text("new")
    assert (out / "config.json").read_text() == "new"
    assert not (out / "model.eqx").exists()  # the old run's files went with it
    assert json.loads((out / MARKER).read_text())["files"] == ["config.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


# ============================== harmful 2 + the README's command sequences
def test_readme_simulate_then_passivity_float32_file_in_float64(tmp_path, monkeypatch):
    """The README's workflow as a new user runs it: `sphnn simulate` in JAX's default
    float32 writes a float32 file, `sphnn passivity` analyses it in float64 (this
    crashed with a JAX dtype TypeError in calculus._trace_term)."""
    monkeypatch.chdir(tmp_path)
    jax.config.update("jax_enable_x64", False)
    try:
        res = _cli("simulate", "mass_spring", "--set", "c=0.3", "--set", "sigma=0.2",
                   "--paths", 50, "--t1", 0.5, "--dt", 0.01, "--out", "paths.npz")
        assert res.exit_code == 0, res.output
        assert np.load("paths.npz")["x"].dtype == np.float32
        again = _cli("simulate", "mass_spring", "--out", "paths.npz")
        assert again.exit_code == 2 and "--force" in again.output
        reports = {}
        for kind in ("weak",):
            res = _cli("passivity", "paths.npz", "--kind", kind)  # switches to float64
            assert res.exit_code == 0, res.output
            reports[kind] = json.loads(res.output)
    finally:
        jax.config.update("jax_enable_x64", True)
    assert reports["weak"]["holds"] is False  # the noise injects σ²/2 per unit time
    assert reports["weak"]["details"]["n_paths"] == 50


def _oscillator_paths(n_paths=20, n_steps=20, dt=0.01, c=0.3, sigma=0.2, seed=0):
    """Euler–Maruyama paths of the damped oscillator in NumPy (no JAX compile)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n_paths, n_steps + 1, 2))
    x[:, 0] = [1.0, 0.0]
    dW = np.sqrt(dt) * rng.standard_normal((n_paths, n_steps, 1))
    for k in range(n_steps):
        q, p = x[:, k, 0], x[:, k, 1]
        x[:, k + 1, 0] = q + p * dt
        x[:, k + 1, 1] = p + (-q - c * p) * dt + sigma * dW[:, k, 0]
    meta = {"system": "mass_spring", "params": {"c": c, "sigma": sigma}, "dt": dt}
    return Trajectory(t=dt * np.arange(n_steps + 1), x=x, dW=dW, meta=meta)


def test_every_command_reads_files_of_either_precision(tmp_path):
    traj = _oscillator_paths()
    verdicts = {}
    for dtype in (np.float32, np.float64):
        cast = Trajectory(t=np.asarray(traj.t, dtype), x=np.asarray(traj.x, dtype),
                          dW=np.asarray(traj.dW, dtype), meta=traj.meta)
        path = cast.save(tmp_path / f"{np.dtype(dtype).name}.npz")
        res = _cli("passivity", path, "--kind", "weak")
        assert res.exit_code == 0, res.output
        verdicts[dtype] = json.loads(res.output)
    # the float32 file differs from the float64 one by rounding only
    assert verdicts[np.float32]["holds"] == verdicts[np.float64]["holds"]
    assert verdicts[np.float32]["margin"] == pytest.approx(verdicts[np.float64]["margin"],
                                                           rel=1e-3, abs=1e-5)
    assert "ledger_finding" not in verdicts[np.float64]["details"]  # a good run: no finding


# The README's `sphnn train ... --out run1` then `sphnn evaluate run1` runs end to end in
# tests/test_nn_cli.py::test_train_then_evaluate_and_load, `reproduce` and `demo` in
# tests/test_experiments.py; here only what those do not cover.


# ================================================== harmful 3: passivity
def _skew_only_near_probe(noise=None):
    x_probe = _probe_state(2)

    def J(x):
        a = 1.0 - jnp.exp(-jnp.sum((x - x_probe) ** 2))  # 0 at the probe, 1 far away
        return jnp.array([[a, 1.0], [-1.0, a]])

    return sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), J, state_dim=2, noise=noise)


def test_ledger_residual_of_the_size_of_the_energy_is_a_finding():
    bad = _skew_only_near_probe()  # passes the single-probe check
    traj = sphnn.simulate(bad, jnp.array([3.0, 0.0]), 3.0, 0.01, n_paths=1)
    H = 0.5 * np.sum(np.asarray(traj.x) ** 2, -1)
    assert H[0, 0] == pytest.approx(4.5) and H[0, -1] > 100  # energy grows, no supply
    for kind in ("strong", "weak"):
        r = sphnn.check_passivity(bad, traj, kind=kind)
        assert r.holds is False, r.verdict
        assert "does not close" in r.verdict and "J must be skew-symmetric" in r.verdict
        assert r.details["ledger_finding"]["ratio"] > 0.9


def test_noisy_weak_verdict_is_not_inconclusive():
    bad = _skew_only_near_probe(noise=jnp.array([[0.0], [0.1]]))
    traj = sphnn.simulate(bad, jnp.array([3.0, 0.0]), 3.0, 0.01, n_paths=20,
                          key=jax.random.key(1))
    r = sphnn.check_passivity(bad, traj, kind="weak")
    assert r.holds is False and "Inconclusive" not in r.verdict
    assert "does not close" in r.verdict


def test_zero_paths_is_an_error_not_nan_verdicts():
    empty = Trajectory(t=np.arange(3.0), x=np.zeros((0, 3, 2)))
    with pytest.raises(ValueError, match=r"at least one path, got 0 \(n_paths ≥ 1\)"):
        sphnn.check_passivity(mass_spring(c=0.3), empty)


def test_a_good_run_has_no_finding():
    traj = _oscillator_paths()
    r = sphnn.check_passivity(mass_spring(c=0.3, sigma=0.2), traj, kind="strong")
    assert "ledger_finding" not in r.details and "does not close" not in r.verdict


def test_validate_on_sampled_states_catches_local_skewness():
    _skew_only_near_probe()  # the default single probe is fooled
    x_probe = _probe_state(2)
    J = lambda x: jnp.array([[1 - jnp.exp(-jnp.sum((x - x_probe) ** 2)), 1.0], [-1.0, 0.0]])
    with pytest.raises(ValueError, match=r"J must be skew-symmetric.*at x ="):
        sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), J, state_dim=2, validate=8)
    with pytest.raises(ValueError, match="J must be skew-symmetric"):
        sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), J, state_dim=2,
                  validate=np.array([[3.0, 0.0]]))
    with pytest.raises(ValueError, match="validate must be True, False, a number of states"):
        sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), J, state_dim=2, validate=-1)


# ====================================================== harmful 4: forcing
@pytest.mark.parametrize("expr, match", [
    ("9**9**9", r"exponent .* too large; expected \|exponent\| ≤ 64"),
    ("t**1e9", "exponent"),
    ("(2.0**60)**60", "has no finite value"),
    ("1e999*t", "not a finite number"),
    ("t" + "+t" * 400, "expected at most 500"),
    ("exp(1000)", "no finite value"),
])
def test_forcing_evaluation_is_bounded(expr, match):
    with pytest.raises(ValueError, match=match):
        parse_forcing(expr)


def test_forcing_on_the_command_line_is_refused_at_once(tmp_path):
    res = _cli("simulate", "mass_spring", "--set", "forcing=9**9**9", "--out", tmp_path / "a.npz")
    assert res.exit_code == 2 and "forcing: exponent" in res.output
    f = parse_forcing("0.2*sin(1.2*t) + 2**3")
    assert float(f(1.0)) == pytest.approx(0.2 * np.sin(1.2) + 8.0)


# =================================================== harmful 5: size guard
def test_memory_guard_refuses_with_estimate_and_way_out():
    sys_ = mass_spring(sigma=0.1)
    est = estimate_run_memory(2, 1000, 1000, noise_dim=1, itemsize=4)
    assert est["saved"] == 2 * 1000 * 1001 * 3 * 4  # x (2) + dW (1) per saved time, ×2
    with pytest.raises(RunTooLargeError) as info:
        check_run_memory(sys_, 10**9, 1000, itemsize=4, available=16 * 2**30)
    msg = str(info.value)
    assert "needs about" in msg and "GiB" in msg and "16 GiB free" in msg
    assert "--paths" in msg and "running statistics" in msg
    assert info.value.estimate > info.value.available
    with pytest.raises(RunTooLargeError, match=r"save fewer states \(.*--save-every ≥ 3\)"):
        check_run_memory(sys_, 1000, 10**6, itemsize=4, available=16 * 2**30)
    assert check_run_memory(sys_, 100, 1000, itemsize=4, available=16 * 2**30)["total"] < 1e7


def test_cli_refuses_a_billion_paths_before_allocating(tmp_path):
    res = _cli("simulate", "mass_spring", "--paths", 1_000_000_000, "--out", tmp_path / "a.npz")
    assert res.exit_code == 2 and "needs about" in res.output and "--paths" in res.output
    assert not (tmp_path / "a.npz").exists()


def test_crafted_meta_with_a_huge_system_is_refused_before_building(tmp_path):
    path = Trajectory(t=np.arange(3.0), x=np.zeros((2, 3, 4)),
                      meta={"system": "agents_ring", "params": {"N": 10**8}}).save(
        tmp_path / "crafted.npz")
    res = _cli("passivity", path)
    assert res.exit_code == 2
    out = " ".join(res.output.split())  # the console may wrap the line anywhere
    assert "200000000 states" in out and "dimension 4" in out, res.output


# ================================================= harmful 6: checkpoint config
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ckpt") / "model"
    nn.save(folder, nn.PHNN(2, width=8, key=jax.random.key(0)))
    return folder


def _crafted(src: Path, dst: Path, edit) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    cfg = json.loads((dst / "config.json").read_text())
    edit(cfg)
    (dst / "config.json").write_text(json.dumps(cfg))
    return dst


@pytest.mark.parametrize("edit, match", [
    (lambda c: c["model"]["kwargs"].update(width=10**9), r"width must be an integer in \[1"),
    (lambda c: c["model"]["kwargs"].update(width=-3), "width must be an integer"),
    (lambda c: c["model"]["kwargs"].update(width=5000), "cannot hold the PHNN"),
    (lambda c: c["model"]["kwargs"].update(depth=2.5), "depth must be an integer"),
    (lambda c: c["model"]["kwargs"].update(evil=1), "takes no argument"),
    (lambda c: c["leaves"].update(file="../../etc/passwd"), "leaves.file must be a file name"),
    (lambda c: c["leaves"].update(file="/etc/passwd"), "leaves.file must be a file name"),
    (lambda c: c["model"].update(kwargs=[1, 2]), "model.kwargs must be a JSON object"),
])
def test_crafted_checkpoint_config_is_refused(checkpoint, tmp_path, edit, match):
    folder = _crafted(checkpoint, tmp_path / "crafted", edit)
    with pytest.raises(nn.CheckpointError, match=match):
        nn.load(folder)


# ========================================= harmful 7: interrupted checkpoints
@pytest.mark.parametrize("interrupt_at", [1, 2, 3])
def test_interrupted_checkpoint_save_leaves_a_loadable_pair(tmp_path, monkeypatch,
                                                            interrupt_at):
    import sphnn.nn.train as train

    old = nn.PHNN(2, width=8, key=jax.random.key(0))
    new = nn.PHNN(2, width=8, key=jax.random.key(1))
    folder = tmp_path / "ckpt"
    nn.save(folder, old)
    real, calls = os.replace, []

    def replace(a, b):
        calls.append(b)
        if len(calls) == interrupt_at:
            raise KeyboardInterrupt
        return real(a, b)

    monkeypatch.setattr(train.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        nn.save(folder, new)
    monkeypatch.setattr(train.os, "replace", real)
    loaded = nn.load(folder)  # old or new, never a mixed pair
    x = jnp.array([0.3, -0.2])
    H = float(loaded.hamiltonian(x))
    assert H in (pytest.approx(float(old.hamiltonian(x))), pytest.approx(float(new.hamiltonian(x))))
    assert not [p.name for p in folder.iterdir() if ".partial-" in p.name]
    nn.save(folder, new)  # the next save completes and tidies up
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.eqx"]
    assert float(nn.load(folder).hamiltonian(x)) == pytest.approx(float(new.hamiltonian(x)))


# ================================================== harmful 8: dt resolution
def test_dt_below_float_resolution_is_refused():
    with pytest.raises(ValueError, match=r"dt = 1e-45 is below what float32 resolves.*--x64"):
        check_time_grid(0.0, 1e-40, 1e-45, dtype=np.float32)
    with pytest.raises(ValueError, match="dt = 1e-10 is below what float32 resolves"):
        check_time_grid(0.0, 1.0, 1e-10, dtype=np.float32)
    assert check_time_grid(0.0, 1e-3, 1e-10, dtype=np.float64) == 10**7
    with pytest.raises(ValueError, match="below what float32 resolves on \\[1e\\+06"):
        check_time_grid(1e6, 1e6 + 1, 0.01, dtype=np.float32)  # t0 + k·dt is lost
    assert check_time_grid(0.0, 10.0, 0.01, dtype=np.float32) == 1000


# ============================================ unclear: CLI values and files
@pytest.mark.parametrize("args, needle", [
    (["simulate", "mass_spring", "--set", "c=abc"], "--set c expects a number"),
    (["simulate", "mass_spring", "--paths", "-5"], "--paths must be an integer ≥ 1"),
    (["simulate", "mass_spring", "--paths", "0"], "--paths must be an integer ≥ 1"),
    (["simulate", "mass_spring", "--t1", "inf"], "--t1 must be a finite number"),
    (["simulate", "mass_spring", "--dt", "0"], "--dt must be a number > 0"),
    (["simulate", "mass_spring", "--x0", "a,b"], "--x0 expects 2 comma-separated numbers"),
    (["simulate", "mass_spring", "--set", "convention=1"], "convention"),
    (["train", "--system", "mass_spring", "--batch-size", "-5"], "--batch-size must be"),
    (["train", "--system", "mass_spring", "--width", "-3"], "--width must be an integer ≥ 1"),
    (["train", "--system", "mass_spring", "--width", "0"], "--width must be an integer ≥ 1"),
    (["train", "--system", "mass_spring", "--lr", "nan"], "--lr must be a finite number"),
    (["train", "--system", "mass_spring", "--n-test", "0"], "--n-test must be an integer"),
    (["reproduce", "agents", "--set", "bogus=1"], "unknown setting(s) ['bogus']"),
    (["reproduce", "agents", "--set", "N=2.5"], "--set N expects an integer"),
])
def test_cli_values_give_one_named_error_line(tmp_path, args, needle):
    out = tmp_path / ("a.npz" if args[0] == "simulate" else "out")
    res = _cli(*args, "--out", out)
    assert res.exit_code == 2, res.output
    assert needle in " ".join(res.output.split()), res.output


def test_cli_output_paths(tmp_path):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir.npz").mkdir()
    for out, needle in ((tmp_path / "adir.npz", "is a folder"),
                        (tmp_path / "afile" / "x.npz", "is a file, not a folder"),
                        (tmp_path / "a.txt", "--out must end in .npz")):
        res = _cli("simulate", "mass_spring", "--out", out)
        assert res.exit_code == 2 and needle in " ".join(res.output.split()), res.output
    res = _cli("train", "--system", "mass_spring", "--out", tmp_path / "afile")
    assert res.exit_code == 2 and "--out must be a folder" in " ".join(res.output.split())


def test_read_only_output_folder(tmp_path, monkeypatch):
    import sphnn.outputs as outputs

    monkeypatch.setattr(outputs.os, "access", lambda *a: False)  # as if read-only (we are root)
    for args in (["simulate", "mass_spring", "--out", tmp_path / "a.npz"],
                 ["train", "--system", "mass_spring", "--out", tmp_path / "run"]):
        res = _cli(*args)
        assert res.exit_code == 2 and "is not writable" in " ".join(res.output.split())


def test_os_and_decode_errors_are_readable(tmp_path):
    msg = error_message(FileExistsError(17, "File exists", "/data/run"))
    assert msg == "/data/run: File exists"  # not "17"
    msg = error_message(UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"))
    assert "not utf-8 text" in msg and "CSV" in msg
    res = _cli("passivity", "/nonexistent/file.npz")
    assert res.exit_code == 2 and "no trajectory file" in res.output
    (tmp_path / "random.csv").write_bytes(bytes(range(256)) * 4)
    res = _cli("train", "--data", tmp_path / "random.csv", "--out", tmp_path / "r", "--steps", 1)
    assert res.exit_code == 2 and "error:" in res.output
    assert res.output.strip() != "error: utf-8" and len(res.output.strip()) > 20


def test_non_npz_files_never_mention_pickle(tmp_path):
    cases = {"text.npz": b"t,q,p\n0,1,2\n", "empty.npz": b"", "png.npz": b"\x89PNG\r\n\x1a\n"}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(TrajectoryFileError) as info:
            Trajectory.load(tmp_path / name)
        msg = str(info.value)
        assert "pickle" not in msg and "is not a readable sphnn trajectory" in msg
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    np.savez(tmp_path / "obj.npz", t=np.arange(2.0), x=np.zeros((1, 2, 1)),
             meta=np.array([{"evil": 1}], dtype=object))
    with pytest.raises(TrajectoryFileError, match="holds Python objects"):
        Trajectory.load(tmp_path / "obj.npz")


@pytest.mark.parametrize("arrays, match", [
    (dict(t=np.arange(3.0), x=np.zeros((1, 3, 2)), meta=np.asarray("[1, 2]")),
     r"meta must be a JSON object"),
    (dict(t=np.arange(3.0), x=np.full((1, 3, 2), "a"), meta=np.asarray("{}")),
     "array 'x' must hold real numbers"),
    (dict(t=np.array([0.0, 2.0, 1.0]), x=np.zeros((1, 3, 2)), meta=np.asarray("{}")),
     "t must be finite and strictly increasing"),
    (dict(t=np.arange(3.0), x=np.full((1, 3, 2), np.nan), meta=np.asarray("{}")),
     "x is not finite"),
    (dict(t=np.arange(3.0), x=np.zeros((1, 3, 2)), dW=np.zeros((1, 3, 1)),
          meta=np.asarray("{}")), r"dW must have shape \(1, 2, 'm'\)"),
    (dict(t=np.arange(3.0), x=np.zeros((1, 3, 2)), meta=np.asarray('{"params": [1]}')),
     r"meta\['params'\] must be a JSON object"),
])
def test_trajectory_file_contents_are_checked(tmp_path, arrays, match):
    np.savez(tmp_path / "f.npz", **arrays)
    with pytest.raises(TrajectoryFileError, match=match):
        Trajectory.load(tmp_path / "f.npz")


# =============================================== unclear: silent coercions (API)
@pytest.mark.parametrize("kwargs, match", [
    (dict(n_paths=2.7), r"n_paths must be an integer ≥ 1, got 2.7"),
    (dict(n_paths=0), "n_paths must be an integer ≥ 1, got 0"),
    (dict(n_paths=-5), "n_paths must be an integer ≥ 1, got -5"),
    (dict(n_paths=True), "n_paths must be an integer"),
    (dict(save_every=2.5), "save_every must be an integer ≥ 1, got 2.5"),
    (dict(t1=float("inf")), "t1 must be a finite number"),
    (dict(t1=-1.0), "t1 must be greater than t0"),
    (dict(dt=0.0), "dt must be a positive number"),
])
def test_run_arguments_are_checked(kwargs, match):
    args = dict(t0=0.0, t1=1.0, dt=0.01, n_paths=10, save_every=1, dtype=np.float64) | kwargs
    with pytest.raises(ValueError, match=match):
        check_run_arguments(args.pop("t0"), args.pop("t1"), args.pop("dt"), **args)
    assert check_integer("n_paths", 3.0) == 3


def test_structure_and_coupling_errors():
    with pytest.raises(ValueError, match="hamiltonian must return a real floating-point"):
        sphnn.PHS(lambda x: jnp.sum(x).astype(jnp.int32), jnp.zeros((2, 2)))
    a = mass_spring(forcing="sin(t)")
    arm = sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), sphnn.canonical_J(1), G=jnp.eye(2))
    with pytest.raises(ValueError, match=r"gyrator\('a', 'b'\): the ports have different sizes"):
        sphnn.interconnect({"a": a, "b": arm}, sphnn.gyrator("a", "b"))
    with pytest.raises(ValueError, match="weights must be finite"):
        sphnn.interconnect({"a": a, "b": mass_spring(forcing="t")},
                           sphnn.gyrator("a", "b", ratio=float("nan")))
    with pytest.raises(TypeError, match="part 'b' is a float, expected a sphnn.PHS"):
        sphnn.interconnect({"a": a, "b": 3.0}, sphnn.gyrator("a", "b"))
    with pytest.raises(ValueError, match="F and E must be finite"):
        sphnn.DiracStructure([[np.nan, 1.0]], [[0.0, 1.0]])


def test_fit_inputs_are_checked():
    data = nn.Dataset(t=np.tile(np.linspace(0, 1, 5), (3, 1)), x=np.zeros((3, 5, 2)),
                      dx=np.zeros((3, 5, 2)))
    model = nn.PHNN(2, width=4)
    with pytest.raises(ValueError, match="batch_size must be an integer ≥ 1, got 0"):
        nn.fit(model, data, nn.qp_loss, steps=1, batch_size=0)
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        nn.fit(model, data, nn.qp_loss, steps=1, lr=float("nan"))
    with pytest.raises(ValueError, match="the model has state_dim = 4 but the training data "
                                         "has 2"):
        nn.fit(nn.PHNN(4, width=4), data, nn.qp_loss, steps=1)
    empty = nn.Dataset(t=np.zeros((0, 5)), x=np.zeros((0, 5, 2)), dx=np.zeros((0, 5, 2)))
    with pytest.raises(ValueError, match=r"the training data is empty \(0 trajectories\)"):
        nn.fit(model, empty, nn.qp_loss, steps=1)
