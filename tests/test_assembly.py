"""Issue 16 (the house), the assembly half: models assembled from parts, one registry of names,
experiments as declared settings, and a CLI that reaches the library
(`sphnn train --data` learns an external forcing)."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

from sphnn import nn, systems
from sphnn.cli import app
from sphnn.experiments import known_settings, reproduce, settings
from sphnn.htmlreport import format_value as format_metric
from sphnn.nn import parts, registry

runner = CliRunner()


def _leaves(model):
    return jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))


# ------------------------------------------------------------------ parts
def test_option_strings_and_explicit_parts_build_the_same_model():
    """The strings are names of parts: the same parts given as modules give the
    same leaves and the same drift and noise, to the bit."""
    key = jax.random.key(3)
    by_name = nn.StochasticPHNN(2, damping="state", diffusion="full", noise_dim=3,
                                state_dependent_noise=True, J="learned", force=True, key=key)
    x = jnp.array([0.4, -0.3])
    kH, kL, kA, kF, kS = jax.random.split(key, 5)
    by_part = nn.StochasticPHNN(
        2, key=key,
        structure=parts.learned_structure(2, key=kA),
        dissipation=parts.state_dissipation(2, init=0.1, width=64, act="tanh", key=kL),
        forcing=parts.forcing(1, key=kF),
        noise=parts.full_noise(2, m=3, init=0.1, state_dependent=True, key=kS))
    assert by_name.config() == by_part.config()  # built-in parts are rebuilt from their names
    for a, b in zip(_leaves(by_name), _leaves(by_part), strict=True):
        assert jnp.array_equal(a, b)
    for a, b in ((by_name.R_matrix(x), by_part.R_matrix(x)),
                 (by_name.raw_noise(x), by_part.raw_noise(x)),
                 (by_name.J_matrix(), by_part.J_matrix()),
                 (by_name.force(0.5), by_part.force(0.5))):
        assert jnp.array_equal(a, b)
    assert by_part.raw_noise(x).shape == (2, 3)
    assert isinstance(by_name.dissipation, parts.StateDissipation)
    assert isinstance(by_name.sigma, parts.FullNoise)


def test_a_part_of_your_own_is_used_and_not_silently_checkpointed(tmp_path):
    class Quartic(eqx.Module):  # H = q⁴/4 + p²/2, one learnable scale
        a: jax.Array

        def __call__(self, x):
            return self.a * x[0] ** 4 / 4 + x[1] ** 2 / 2

    model = nn.PHNN(2, damping=None, hamiltonian=Quartic(jnp.array(1.0)))
    x = jnp.array([1.5, 0.2])
    np.testing.assert_allclose(model.drift(0.0, x), [0.2, -(1.5**3)], rtol=1e-12)
    with pytest.raises(ValueError, match="part.s. of your own .hamiltonian."):
        nn.save(tmp_path / "ck", model)


@pytest.mark.unchecked  # the library's own message for a value its Literal annotation excludes
def test_unknown_damping_is_refused_by_name():
    with pytest.raises(ValueError, match="damping must be 'dissipative', 'free' or None"):
        nn.PHNN(2, damping="sticky")


def test_registry_one_table_of_names_for_the_api_and_the_cli():
    assert registry.MODELS["stochastic-phnn"] is nn.StochasticPHNN
    assert registry.MODELS["StochasticPHNN"] is nn.StochasticPHNN  # checkpoints' spelling
    assert registry.LOSSES.canonical("drift-diffusion") == "dd"
    assert registry.loss("dd", lam=2.0, alpha=0.0).name == nn.drift_diffusion_loss(2.0, 0.0).name
    with pytest.raises(ValueError, match="unknown model 'phn'.*'phnn'"):
        registry.MODELS.canonical("phn")
    with pytest.raises(ValueError, match=r"diffusion must be one of \['diagonal', 'full'\]"):
        registry.part("noise", "sparse", 2, init=0.1, key=jax.random.key(0))
    help_text = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "400"}).output
    for name in registry.TRAINABLE_MODELS + registry.TRAIN_LOSSES:
        assert name in help_text
    result = runner.invoke(app, ["train", "--system", "mass_spring", "--model", "phn", "--out",
                                 "unused"])
    assert result.exit_code == 2 and "--model must be one of" in result.output


# --------------------------------------------------------------- settings
def test_experiment_settings_are_declared_and_overrides_validated():
    quick = settings("mass-spring")
    assert quick.steps == 1500 and settings("mass-spring", "full").steps == 10000
    s = settings("mass-spring", overrides={"steps": 30.0, "lr": 1, "centred_variant": "false"})
    assert (s.steps, s.lr, s.centred_variant) == (30, 1.0, False)
    assert isinstance(s.steps, int) and isinstance(s.lr, float)
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['stpes'\]"):
        settings("mass-spring", overrides={"stpes": 30})
    with pytest.raises(ValueError, match="--set steps expects an integer"):
        settings("mass-spring", overrides={"steps": 2.5})
    with pytest.raises(dataclass_error()):
        quick.steps = 3  # frozen
    assert known_settings("agents") == {"N", "paths", "t1", "dt", "big_N"}


def dataclass_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


def test_reproduce_refuses_a_bad_value_before_running(tmp_path):
    with pytest.raises(ValueError, match="--set paths expects an integer"):
        reproduce("agents", tmp_path, overrides={"paths": "many"})
    assert not (tmp_path / "agents").exists()


def test_report_formats_lists_as_numbers_not_json():
    assert format_metric([0.123456, 2.0]) == "0.1235, 2"
    assert format_metric([[1.0, 0.0], [0.0, 0.25]]) == "(1, 0); (0, 0.25)"


# ---------------------------------------------------- the CLI and forcing
def test_train_data_learns_the_forcing_of_forced_duffing(tmp_path):
    """Forced Duffing (γ sin ωt, γ = 0.2, ω = 1.2, δ = 0.3) saved as a data file:
    `sphnn train --data --forcing` learns F_θ(t) ≈ γ sin ωt (up to the constant
    that a learned H absorbs) and the damping δ."""
    truth = systems.duffing()
    data = nn.generate(truth, 8, 10.0, 0.05, key=jax.random.key(1), x0=nn.uniform(-1.5, 1.5))
    path = data.save(tmp_path / "forced.npz")
    out = tmp_path / "run"
    result = runner.invoke(app, ["train", "--data", str(path), "--model", "phnn", "--forcing",
                                 "--steps", "1000", "--width", "32", "--lr", "1e-2",
                                 "--out", str(out), "--x64"])
    assert result.exit_code == 0, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    t = np.asarray(metrics["forcing"]["t"])
    F = np.asarray(metrics["forcing"]["F"])[:, 0]
    F_true = 0.2 * np.sin(1.2 * t)
    F = F - (F.mean() - F_true.mean())
    rel = np.sqrt(np.mean((F - F_true) ** 2) / np.mean(F_true**2))
    assert rel < 0.5, rel  # measured 0.37; F = 0 gives 1
    model = nn.load(out)
    assert model.forcing is not None and json.loads(
        (out / "config.json").read_text())["run"]["forcing"] is True
    assert float(-model.damping()[0, 0]) == pytest.approx(0.3, rel=0.2)  # measured 0.315
    # --force still means "overwrite": a second run refuses without it
    again = runner.invoke(app, ["train", "--data", str(path), "--forcing", "--steps", "1",
                                "--out", str(out)])
    assert again.exit_code == 2 and "--force" in again.output
    bad = runner.invoke(app, ["train", "--data", str(path), "--loss", "ver", "--loss-option",
                              "n_rolouts=8", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and "n_rolouts: not an option of --loss ver" in bad.output
    wrong = runner.invoke(app, ["train", "--data", str(path), "--model", "hnn", "--damping",
                                "free", "--out", str(tmp_path / "bad")])
    assert wrong.exit_code == 2 and "--damping: not an option of --model hnn" in wrong.output
