"""Experiment ``passivity``: strong vs weak vs mean-square passivity (paper §3, MSP remarks).

Five systems, each simulated with many paths and tested by
[`sphnn.check_passivity`][sphnn.check_passivity]:

- ``deterministic``: damped forced mass-spring, no noise — strongly passive;
- ``structure_noise``: the same with its structure driven by ``Z = t + ε_S W``
  (paper eq. (9)) — the dissipation ``−∫∇HᵀR∇H δZ`` changes sign along
  single paths (eq. (31)), so strong passivity fails, weak holds;
- ``additive_noise``: small damping, large additive σ — noise injects energy
  ``σ²/2`` per unit time, weak passivity fails;
- ``rotation_stratonovich``: coisotropic ``Σ = cJx`` read in the Stratonovich
  sense — H is conserved on every path (strong, weak, MSP hold);
- ``rotation_ito``: the same Σ read in the Itô sense — coisotropic, R ⪰ 0, yet
  ``LH = c²|x|²/2 > 0``: the paper's MSP sufficiency claim (eq.
  (52)) drops ``½ tr(ΣΣᵀ∇²H)``, and the check shows it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from .. import plots
from ..energy import check_passivity
from ..simulate import simulate
from ..structure import PHS, canonical_J
from ..systems import mass_spring, stochastic_rotation
from ..systems.forcing import forcing_control
from .base import Claim, Context, Result
from .settings import Settings


@dataclass(frozen=True)
class PassivitySettings(Settings):
    """The settings of the passivity checks: the defaults are the quick profile."""

    paths: int = 200
    t1: float = 5.0
    dt: float = 0.01
    structure_noise: float = 0.5

    @classmethod
    def full(cls):
        """The paper-sized profile."""
        return cls(paths=2000, t1=20.0)


SETTINGS = PassivitySettings


KINDS = ("strong", "weak", "msp")


def _structure_driven(eps: float) -> PHS:
    base = mass_spring(c=0.3)
    return PHS(base.hamiltonian, canonical_J(1), R=base.R, G=base.G, structure_noise=eps,
               control=forcing_control("0.5*sin(3*t)"), name="mass_spring_structure_noise",
               params={"c": 0.3, "structure_noise": eps, "forcing": "0.5*sin(3*t)"})


def cases(eps_s: float) -> dict:
    """The systems of this experiment with their schemes."""
    return {
        "deterministic": (mass_spring(c=0.3, forcing="0.5*sin(3*t)"), "midpoint"),
        "structure_noise": (_structure_driven(eps_s), "midpoint"),
        "additive_noise": (mass_spring(c=0.02, sigma=1.0), "euler_maruyama"),
        "rotation_stratonovich": (stochastic_rotation(0.8), "midpoint"),
        "rotation_ito": (stochastic_rotation(0.8, convention="ito"), "euler_maruyama"),
    }


def run(ctx: Context) -> Result:
    s = PassivitySettings.of(ctx)
    paths = s.paths
    T = s.t1
    dt = s.dt
    eps_s = s.structure_noise
    confidence = 0.99
    x0 = jnp.array([1.0, 0.0])
    reports: dict[str, dict] = {}
    series = {}
    for i, (name, (system, scheme)) in enumerate(cases(eps_s).items()):
        traj = simulate(system, x0, T, dt, key=ctx.key(i), n_paths=paths, scheme=scheme,
                        progress=ctx.progress)
        reports[name] = {k: check_passivity(system, traj, kind=k, confidence=confidence)
                         for k in KINDS}
        series[name] = reports[name]["weak"].series
        if name == "structure_noise":
            strong_series = reports[name]["strong"].series

    figs = []
    t = series["deterministic"]["t"]
    figs.append(plots.energy_vs_time(
        t, {name: s["mean"] for name, s in series.items()},
        ctx.figures / "weak_passivity_bands.png",
        bands={name: (s["lo"], s["hi"]) for name, s in series.items()},
        ylabel="E[H(X_t) − H(X_0)] − E[supply]", symlog=1e-3, zero_line=True,
        title=f"weak passivity: mean excess, {int(100 * confidence)} % bands (≤ 0 passive)"))
    excess = np.asarray(strong_series["excess"])
    figs.append(plots.paths_vs_time(
        np.asarray(strong_series["t"]), excess[:8], ctx.figures / "strong_passivity_paths.png",
        ylabel="H(X_t) − H(X_0) − ∫uᵀy δZ^C", zero_line=True,
        title=f"ε_S = {eps_s}: pathwise excess on 8 paths (> 0 violates)"))
    names = list(reports)
    frac = [reports[n]["strong"].details["fraction_violating"] for n in names]
    figs.append(plots.bars(names, frac, ctx.figures / "strong_violation_fraction.png",
                           ylabel="fraction of paths violating strong passivity",
                           title="strong (pathwise) passivity"))

    def verdict(name, kind):
        return reports[name][kind].holds

    def word(holds):
        return {True: "holds", False: "violated", None: "inconclusive"}[holds]

    sn = reports["structure_noise"]
    ri = reports["rotation_ito"]
    rs = reports["rotation_stratonovich"]
    growth = ri["msp"].details.get("drift_max", ri["msp"].margin)
    claims = [
        Claim("R ⪰ 0 alone does not give strong passivity (eq. (31))",
              "strong passivity can fail; weak passivity is the tractable requirement",
              f"ε_S = {eps_s}: {100 * sn['strong'].details['fraction_violating']:.0f} % of paths "
              f"violate strong passivity; weak passivity {word(sn['weak'].holds)}",
              sn["strong"].details["fraction_violating"] > 0.5 and sn["weak"].holds is not False),
        Claim("noise can inject energy (§3)", "a semimartingale can introduce energy influx",
              f"additive σ = 1, c = 0.02: weak passivity "
              f"{'violated' if verdict('additive_noise', 'weak') is False else 'not violated'}"
              f" (max mean excess {reports['additive_noise']['weak'].margin:.3g})",
              verdict("additive_noise", "weak") is False),
        Claim("R ⪰ 0 and coisotropy (Itô form) give E-passivity (eq. (54))",
              "LH = −∇HᵀR∇H + yᵀu ≤ yᵀu",
              f"coisotropic Itô rotation: MSP {word(ri['msp'].holds)}, weak passivity "
              f"{word(ri['weak'].holds)}; LH − yᵀu up to {growth:.3g} (= c²|x|²/2)",
              ri["msp"].holds is True and ri["weak"].holds is not False,
              "the paper drops ½tr(ΣΣᵀ∇²H), which coisotropy does not remove"),
        Claim("coisotropic noise read in the Stratonovich sense keeps the pathwise balance",
              "H(X_t) − H(X_0) = ∫⟨∇H, δX⟩ (eq. (46)) with ∇HᵀΣ = 0",
              f"strong passivity {word(rs['strong'].holds)}, worst excess "
              f"{rs['strong'].margin:.1e}",
              rs["strong"].holds is True and rs["weak"].holds is not False),
    ]
    metrics = {name: {kind: {"holds": r.holds, "margin": float(r.margin)}
                      for kind, r in rep.items()} for name, rep in reports.items()}
    metrics["structure_noise"]["strong"]["fraction_violating"] = float(
        sn["strong"].details["fraction_violating"])
    config = {"paths": paths, "t1": T, "dt": dt, "structure_noise": eps_s,
              "confidence": confidence, "x0": [1.0, 0.0],
              "cases": {n: s for n, (_, s) in cases(eps_s).items()}}
    verdicts = "\n".join(
        f"- **{name}** — " + " ".join(f"*{k}*: {r.verdict}" for k, r in rep.items())
        for name, rep in reports.items())
    summary = (f"{paths} paths per system on t ∈ [0, {T:g}], dt = {dt}. Verdicts:\n\n"
               + verdicts)
    return Result(config, metrics, claims, [f"figures/{f.name}" for f in figs], summary)
