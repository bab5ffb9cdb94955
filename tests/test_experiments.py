"""`sphnn reproduce` and `sphnn demo`: every promised file is written, the HTML page
links only to files that exist, and nothing is overwritten without --force."""

import hashlib
import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sphnn.cli import app

runner = CliRunner()


def _linked_files(index: Path) -> list[str]:
    html = index.read_text()
    return re.findall(r"(?:src|href)='([^'#][^']*)'", html)


def _assert_experiment_folder(folder: Path):
    for name in ("config.json", "metrics.json", "report.md"):
        assert (folder / name).is_file(), name
    figures = sorted((folder / "figures").glob("*.png"))
    assert figures, "no figures written"
    assert all(f.stat().st_size > 5000 for f in figures)  # real plots, not empty canvases
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["claims"], "an experiment must record the paper's claims"
    for claim in metrics["claims"]:
        assert set(claim) >= {"claim", "paper", "measured", "holds"}
    report = (folder / "report.md").read_text()
    for f in figures:  # the report shows every figure it wrote
        assert f"figures/{f.name}" in report


def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_reproduce_writes_every_file_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "runs"
    args = ["reproduce", "agents", "--quick", "--out", str(out),
            "--set", "N=4", "--set", "paths=300", "--set", "t1=1.0", "--set", "big_N=200"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    _assert_experiment_folder(out / "agents")
    index = out / "index.html"
    links = _linked_files(index)
    assert any(link.endswith(".png") for link in links)
    for link in links:
        assert (out / link).is_file(), f"index.html links to a missing file: {link}"
    config = json.loads((out / "agents" / "config.json").read_text())
    assert config["N"] == 4 and config["paths"] == 300 and config["profile"] == "quick"
    claims = json.loads((out / "agents" / "metrics.json").read_text())["claims"]
    assert all(c["holds"] for c in claims), claims

    before = _digest(out)
    again = runner.invoke(app, args)
    assert again.exit_code == 2
    assert "--force" in again.output
    assert _digest(out) == before  # the first run's files are untouched


def test_reproduce_rejects_unknown_experiment(tmp_path):
    result = runner.invoke(app, ["reproduce", "nope", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "unknown experiment 'nope'" in result.output


@pytest.mark.slow  # CI runs reproduce end to end in test_reproduce_writes_every_file_and_refuses…
@pytest.mark.parametrize("name", ["mass-spring"])
def test_reproduce_learning_experiment_with_a_tiny_override(tmp_path, name):
    out = tmp_path / "runs"
    tiny = ["steps=30", "n_traj=4", "t1=5", "centred_variant=false", "noisy_qp_variant=false",
            "state_noise=false", "sde_paths=20", "n_eval=3"]
    args = ["reproduce", name, "--quick", "--out", str(out)]
    for setting in tiny:
        args += ["--set", setting]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    _assert_experiment_folder(out / name)
    for link in _linked_files(out / "index.html"):
        assert (out / link).is_file(), link


def test_control_settings_are_declared_and_validated():
    from sphnn import experiments

    quick, full = experiments.settings("control"), experiments.settings("control", "full")
    assert quick.paths == 1000 and quick.sigmas == (0.0, 0.003, 0.006, 0.01)
    assert full.paths == 4000 and full.ms_dt == 0.002 and len(full.sigmas) == 5
    s = experiments.settings("control", "quick", {"sigmas": [0, 0.01], "controllers": ["lqr"]})
    assert s.sigmas == (0.0, 0.01) and s.controllers == ("lqr",)
    for bad, says in (({"pahts": 3}, "unknown setting"), ({"paths": 2.5}, "integer"),
                      ({"controllers": ["pid"]}, "controllers"), ({"sigmas": [-1]}, "≥ 0")):
        with pytest.raises(ValueError, match=says):
            experiments.settings("control", "quick", bad)
    assert "ctx.setting" not in Path(experiments.__file__).with_name("control.py").read_text()


def test_demo_fastest_setting(tmp_path):
    out = tmp_path / "demo"
    result = runner.invoke(app, ["demo", "--fast", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "energy ledger" in result.output and "weak" in result.output
    _assert_experiment_folder(out / "demo")
    metrics = json.loads((out / "demo" / "metrics.json").read_text())
    # Exact identities of the ledger: injected = σ²T/2, stored = Σ of the other terms.
    ledger = metrics["ledger_at_T"]
    assert ledger["injected"] == pytest.approx(0.3**2 / 2 * 10.0, rel=1e-9)
    parts = sum(ledger[k] for k in ("dissipated", "supplied", "injected", "martingale",
                                    "residual"))
    assert ledger["stored"] == pytest.approx(parts, abs=1e-10)
    for link in _linked_files(out / "index.html"):
        assert (out / link).is_file(), link
    again = runner.invoke(app, ["demo", "--fast", "--out", str(out)])
    assert again.exit_code == 2 and "--force" in again.output
