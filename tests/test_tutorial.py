"""docs/tutorial.md runs: its Python blocks are executed in order and its
`sphnn ...` command lines through the CLI, in a scratch folder.

The default test is the small version (``SPHNN_TUTORIAL_FAST=1``: fewer paths,
30 training steps); ``pytest -m slow tests/test_tutorial.py`` runs it as
written and checks what the issue asks and the tutorial claims: σ_p within
10 % and the drift within 5 % relative RMS with the CLI defaults (the EKF
transition likelihood, 4000 steps), and ``--loss nll`` training to the end.
"""

import json
import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sphnn.cli import app

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"


def blocks(text: str):
    """``(language, code)`` of each fenced block, in order."""
    return re.findall(r"```(python|bash)\n(.*?)```", text, flags=re.S)


def run_tutorial(tmp_path, monkeypatch, fast: bool, extra_cli=()):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SPHNN_TUTORIAL_FAST", "1" if fast else "0")
    runner = CliRunner()
    namespace: dict = {"__name__": "tutorial"}
    outputs = []
    for lang, code in blocks(TUTORIAL.read_text()):
        if lang == "python":
            exec(compile(code, str(TUTORIAL), "exec"), namespace)  # noqa: S102
            continue
        for line in code.strip().splitlines():
            args = shlex.split(line)
            assert args[0] == "sphnn", line
            if fast and "nll" in args:
                continue  # the small version trains once (test_newcomer covers nll's guard)
            if args[1] == "train":
                args += list(extra_cli)
            res = runner.invoke(app, args[1:])
            assert res.exit_code == 0, (line, res.output)
            outputs.append(res.output)
    return namespace, outputs


def test_tutorial_runs(tmp_path, monkeypatch):
    ns, outputs = run_tutorial(tmp_path, monkeypatch, fast=True,
                               extra_cli=("--steps", "30", "--width", "8"))
    assert (tmp_path / "pendulum.csv").read_text().startswith("trajectory,t,q,p\n")
    for f in ("ledger", "weak_passivity", "learned_vs_true", "phase"):
        assert (tmp_path / "figures" / f"{f}.png").exists()
    assert ns["weak"].holds is False  # the noise injects before friction acts
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["law"]["truth"] == "system" and "drift" in truth and "sigma" in truth
    assert "completed 30 steps" in " ".join(" ".join(outputs).split())
    run = json.loads((tmp_path / "run" / "config.json").read_text())["run"]
    assert run["loss"] == "ekf" and run["loss_name"].startswith("ekf(substeps=1")
    check_evaluate(tmp_path)


def check_evaluate(tmp_path):
    """`sphnn evaluate` gives train's numbers exactly; other data, seed and reference
    go to --out only, never over the run's metrics.json."""
    runner = CliRunner()
    run = tmp_path / "run"
    saved = json.loads((run / "metrics.json").read_text())
    res = runner.invoke(app, ["evaluate", str(run)])
    assert res.exit_code == 0, res.output
    assert json.loads((run / "metrics.json").read_text()) == saved
    assert f"{saved['state_mse']:.4g}" in res.output
    lines = (tmp_path / "pendulum.csv").read_text().splitlines()
    (tmp_path / "mine.csv").write_text("\n".join(
        [lines[0]] + [r for r in lines[1:] if int(r.split(",")[0]) < 3]) + "\n")
    res = runner.invoke(app, ["evaluate", str(run), "--data", str(tmp_path / "mine.csv"),
                              "--seed", "5", "--reference", "pendulum", "--set", "c=0.5",
                              "--set", "sigma=0.3", "--out", str(tmp_path / "mine.json")])
    assert res.exit_code == 0, res.output
    mine = json.loads((tmp_path / "mine.json").read_text())
    assert mine["n_test"] == 3 and mine["law"]["n_states"] == 3
    assert mine["sigma"]["std_true"][1] == pytest.approx(0.3)
    assert json.loads((run / "metrics.json").read_text()) == saved
    res = runner.invoke(app, ["evaluate", str(run), "--set", "c=1"])
    assert res.exit_code == 2 and "--reference" in res.output


@pytest.mark.slow
def test_tutorial_full_numbers(tmp_path, monkeypatch):
    ns, outputs = run_tutorial(tmp_path, monkeypatch, fast=False)
    assert abs(ns["sigma_p"] / 0.3 - 1) < 0.10
    assert ns["drift"]["rel_error"] < 0.05
    run = json.loads((tmp_path / "run" / "config.json").read_text())["run"]
    assert run["loss"] == "ekf" and run["steps"] == 4000
    nll = json.loads((tmp_path / "run-nll" / "metrics.json").read_text())
    assert nll["stopped"] == "completed"
