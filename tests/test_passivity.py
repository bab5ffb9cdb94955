"""Passivity verdicts (Definition def:passivity, eq:passive, SPEC §1): strong,
weak, mean-square and discrete, on systems whose answer is known."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import PHS, PassivityReport, canonical_J, check_passivity
from sphnn.saved import check_passivity_file
from sphnn.systems import mass_spring, stochastic_rotation

X0 = jnp.array([1.0, 0.5])


def run(sys, scheme="midpoint", P=200, T=3.0, dt=0.01, seed=0, **kw):
    return sphnn.simulate(sys, X0, T, dt, key=jax.random.key(seed), n_paths=P, scheme=scheme,
                          **kw)


@pytest.mark.parametrize("scheme", ["euler_maruyama", "midpoint"])
def test_damped_spring_without_noise_is_passive(scheme):
    sys = mass_spring(c=0.3, forcing="sin(3*t)")
    traj = run(sys, scheme, P=1)
    for kind in ("strong", "weak", "msp", "discrete"):
        r = check_passivity(sys, traj, kind)
        assert r.holds is True, (kind, r.verdict)
    r = check_passivity(sys, traj, "strong")
    assert r.details["n_violating"] == 0 and "Strongly passive" in r.verdict
    if scheme != "midpoint":
        return
    # the test can fail: an active element (negative damping) is caught
    active = PHS(lambda x: 0.5 * jnp.sum(x**2), canonical_J(1),
                 R=jnp.diag(jnp.array([0.0, 0.3])), G=jnp.array([[0.0], [1.0]]),
                 extra_drift=lambda x: jnp.array([0.0, 0.6 * x[1]]))
    r = check_passivity(active, run(active, scheme, P=1), "strong")
    assert r.holds is False and r.details["first_violation_time"] is not None


@pytest.fixture(scope="module")
def structure_driven():
    """Damped mass-spring whose structure is driven by Z = t + ε_S W, ε_S = 0.5."""
    sys = PHS(lambda x: 0.5 * jnp.sum(x**2), canonical_J(1), R=jnp.diag(jnp.array([0.0, 0.5])),
              G=jnp.array([[0.0], [1.0]]), structure_noise=0.5)
    return sys, run(sys, P=400, T=3.0, dt=0.01)


def test_structure_noise_breaks_strong_but_not_weak_passivity(structure_driven):
    sys, traj = structure_driven
    strong = check_passivity(sys, traj, "strong")
    assert strong.holds is False
    assert strong.details["fraction_violating"] > 0.5
    assert "structure driver" in strong.verdict
    weak = check_passivity(sys, traj, "weak")
    assert weak.holds is not False  # no time with a lower confidence bound above 0
    lo = weak.series["lo"][1:]
    assert lo.max() <= weak.details["allowance_max"]
    # the expected energy does decrease: the dissipation wins on average
    assert weak.series["mean"][-1] < -0.1 and weak.series["hi"][-1] < 0


def test_additive_noise_violates_weak_passivity():
    sys = mass_spring(c=0.05, sigma=1.0)
    traj = run(sys, P=200)
    weak = check_passivity(sys, traj, "weak")
    assert weak.holds is False and weak.ci[0] > 0
    assert "Not weakly passive" in weak.verdict
    msp = check_passivity(sys, traj, "msp")
    assert msp.holds is False
    assert msp.conditions["coisotropic noise ∇HᵀΣ = 0"] is False
    assert msp.details["ito_trace_term_max"] == pytest.approx(0.5, rel=1e-9)  # σ²/2m
    disc = check_passivity(sys, traj, "discrete")
    assert disc.holds is False


@pytest.fixture(scope="module")
def rotation_pair():
    out = {}
    for convention in ("stratonovich", "ito"):
        sys = stochastic_rotation(c=0.8, convention=convention)
        out[convention] = (sys, run(sys, P=200, T=2.0))
    return out


def test_stratonovich_rotation_is_passive(rotation_pair):
    sys, traj = rotation_pair["stratonovich"]
    for kind in ("strong", "weak", "msp", "discrete"):
        r = check_passivity(sys, traj, kind)
        assert r.holds is True, (kind, r.verdict)
    msp = check_passivity(sys, traj, "msp")
    # the Itô trace term is there (c²|x|²/2) but the Itô correction cancels it
    assert msp.details["ito_trace_term_max"] > 0.3
    assert abs(msp.details["energy_injection_max"]) < 1e-12


def test_ito_rotation_fails_despite_the_papers_conditions(rotation_pair):
    """Coisotropic and R = 0, yet the Itô reading injects ½tr(ΣΣᵀ∇²H) = c²|x|²/2."""
    sys, traj = rotation_pair["ito"]
    weak = check_passivity(sys, traj, "weak")
    assert weak.holds is False
    # E H_T = H_0 e^{c²T} for the Itô reading (LH = c² H)
    H0 = 0.5 * float(X0 @ X0)
    assert weak.margin == pytest.approx(H0 * (np.exp(0.64 * 2.0) - 1), rel=0.02)
    msp = check_passivity(sys, traj, "msp")
    assert msp.holds is False
    assert msp.conditions["R ⪰ 0 on the visited states"] is True
    assert msp.conditions["coisotropic noise ∇HᵀΣ = 0"] is True
    assert msp.conditions["V_t = H(X_t) − ∫uᵀy ds has drift LH − yᵀu ≤ 0 (supermartingale)"] \
        is False
    assert "do not suffice" in msp.verdict
    assert check_passivity(sys, traj, "strong").details["fraction_violating"] == 1.0
    assert check_passivity(sys, traj, "discrete").holds is False


def test_inconclusive_when_the_band_straddles_zero():
    sys = mass_spring(c=0.0, sigma=0.01)  # E H grows by σ²t/2, tiny against the spread
    traj = run(sys, P=50, T=1.0, save_every=10, seed=1)
    r = check_passivity(sys, traj, "weak")
    assert r.holds is None and r.ci[0] < 0 < r.ci[1]
    assert "Inconclusive" in r.verdict


def test_report_json_file_and_errors(tmp_path, rotation_pair):
    sys, traj = rotation_pair["ito"]
    r = check_passivity(sys, traj, "weak", confidence=0.95)
    assert isinstance(r, PassivityReport) and r.confidence == 0.95
    data = json.loads(r.to_json())
    assert data["holds"] is False and data["kind"] == "weak" and len(data["ci"]) == 2
    assert "series" not in data
    path = traj.save(tmp_path / "rot.npz")
    again = check_passivity_file(path, "weak", confidence=0.95)
    assert again.holds is False and again.margin == pytest.approx(r.margin, rel=1e-12)
    assert again.details["system"] == "stochastic_rotation"
    with pytest.raises(ValueError, match="unknown passivity kind"):
        check_passivity(sys, traj, "pathwise")
    with pytest.raises(ValueError, match="confidence"):
        check_passivity(sys, traj, "weak", confidence=1.5)


def test_cli_passivity(tmp_path):
    """``sphnn simulate --scheme midpoint`` then ``sphnn passivity FILE --kind ...``."""
    from typer.testing import CliRunner

    from sphnn.cli import app

    runner = CliRunner()
    path = tmp_path / "rot.npz"
    sim = runner.invoke(app, ["simulate", "stochastic_rotation", "--set", "convention=ito",
                              "--paths", "50", "--t1", "1", "--dt", "0.05", "--scheme",
                              "midpoint", "--x64", "--out", str(path)])
    assert sim.exit_code == 0, sim.output
    result = runner.invoke(app, ["passivity", str(path), "--kind", "msp"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["kind"] == "msp" and data["holds"] is False
    assert data["conditions"]["coisotropic noise ∇HᵀΣ = 0"] is True
    assert data["details"]["scheme"] == "midpoint"
    bad = runner.invoke(app, ["passivity", str(path), "--kind", "nope"])
    assert bad.exit_code == 2 and "unknown passivity kind" in bad.output
