"""`sphnn train` / `sphnn evaluate` and sphnn.nn.load of their output folder."""

import json

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

from sphnn import nn
from sphnn.cli import app

runner = CliRunner()


@pytest.mark.slow  # CI covers train → evaluate from the CLI in test_tutorial and test_compositional
def test_train_then_evaluate_and_load(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["train", "--system", "mass_spring", "--set", "c=0.3",
                              "--model", "phnn", "--loss", "qp", "--steps", "200",
                              "--seed", "1", "--n-traj", "6", "--n-test", "3", "--t1", "10",
                              "--x64", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "state MSE" in res.output
    for f in ("config.json", "model.eqx", "history.json", "metrics.json", "test.npz",
              "train.npz"):
        assert (out / f).exists(), f
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["run"]["data"]["n_test"] == 3 and cfg["run"]["model"] == "phnn"
    model = nn.load(out)
    assert isinstance(model, nn.PHNN)
    metrics = json.loads((out / "metrics.json").read_text())
    test = nn.load_trajectories(out / "test.npz")
    pred = nn.rollout(model, test.x[:, 0], test.t[0])
    assert nn.state_mse(test.x, pred) == pytest.approx(metrics["state_mse"], rel=1e-9)
    # evaluate prints the same table from the folder
    res = runner.invoke(app, ["evaluate", str(out)])
    assert res.exit_code == 0, res.output
    assert f"{metrics['state_mse']:.4g}" in res.output
    # a non-empty output folder is not overwritten silently
    res = runner.invoke(app, ["train", "--system", "mass_spring", "--steps", "5",
                              "--out", str(out)])
    assert res.exit_code == 2 and "--force" in res.output


def test_train_on_user_csv_and_errors(tmp_path):
    rows = []
    for k in range(6):
        q0 = 0.2 * (k + 1)
        for i in range(60):
            t = 0.1 * i
            rows.append(f"{k},{t},{q0 * np.cos(t)},{-q0 * np.sin(t)}")
    csv = tmp_path / "mine.csv"
    csv.write_text("trajectory,t,q,p\n" + "\n".join(rows) + "\n")
    out = tmp_path / "hnn"
    res = runner.invoke(app, ["train", "--data", str(csv), "--model", "hnn", "--loss", "qp",
                              "--steps", "100", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert isinstance(nn.load(out), nn.HNN)
    _assert_train_report(out)

    res = runner.invoke(app, ["train", "--system", "mass_spring", "--data", str(csv),
                              "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "exactly one of" in res.output
    res = runner.invoke(app, ["train", "--system", "mass_spring", "--model", "phnn",
                              "--loss", "dd", "--steps", "5", "--n-traj", "3",
                              "--t1", "1", "--out", str(tmp_path / "y")])
    assert res.exit_code == 2 and "StochasticPHNN" in res.output
    res = runner.invoke(app, ["evaluate", str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "config.json" in res.output


def _assert_train_report(out):
    """report.html: the metrics as formatted tables (no raw JSON list) and the loss curve."""
    page = (out / "report.html").read_text()
    metrics = json.loads((out / "metrics.json").read_text())
    assert "<h2>Test metrics</h2>" in page and "<table>" in page
    assert f"<td>state MSE (test rollout)</td><td>{metrics['state_mse']:.4g}</td>" in page
    assert "<img src='loss.png'" in page and (out / "loss.png").stat().st_size > 5000
    table = page.split("<h2>All metrics</h2>")[1].split("<h2>Configuration</h2>")[0]
    assert "[" not in table  # lists shown as formatted entries, never raw JSON
    history = json.loads((out / "history.json").read_text())
    assert len(history["step"]) >= 2


def test_train_help_shows_data_defaults():
    res = runner.invoke(app, ["train", "--help"])
    assert res.exit_code == 0
    text = " ".join(res.output.split())
    assert "mass_spring: 25 trajectories" in text and "dt = 0.1" in text
    assert "--n-traj" in res.output and "--t1" in res.output
    centred = next(line for line in res.output.splitlines() if "--no-centred" in line)
    assert "<bool>" not in centred  # a flag pair shows no type


@pytest.mark.parametrize("command", [[], ["simulate"], ["demo"], ["reproduce"], ["passivity"],
                                     ["train"], ["evaluate"], ["control"], ["systems"]])
def test_flags_are_shown_without_a_value(command):
    res = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "<bool>" not in res.output
    if command not in ([], ["systems"]):
        assert "<str>" in res.output or "<int>" in res.output  # the other options keep theirs


@pytest.mark.slow  # the paper's dd loss from the CLI; CI trains the default (ekf) in test_tutorial
def test_sphnn_training_from_cli_reports_sigma(tmp_path):
    out = tmp_path / "s"
    res = runner.invoke(app, ["train", "--system", "mass_spring", "--set", "sigma=0.2",
                              "--set", "c=0.3", "--model", "sphnn", "--loss", "dd",
                              "--centred", "--steps", "300", "--n-traj", "8", "--n-test", "2",
                              "--t1", "6", "--out", str(out)])
    assert res.exit_code == 0, res.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert "sigma" in metrics and "law" in metrics
    assert abs(metrics["sigma"]["std_learned"][1] / 0.2 - 1) < 0.25
    jax.clear_caches()
