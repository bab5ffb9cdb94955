"""The verdicts of the passivity tests in words.

Every function here turns a report's numbers (``details``, ``conditions``,
``holds``, ``margin``, ``ci``) and the few facts a test hands over into the
sentence a user reads; no function here computes a test.
"""

from __future__ import annotations

from ._report import PassivityReport
from ._tests import RESIDUAL_FINDING, residual_finding

__all__ = [
    "LEDGER_CONDITION", "discrete", "finding_message", "ledger_finding", "msp", "msp_monotone",
    "render", "streamed_weak", "strong", "weak",
]

LEDGER_CONDITION = "the energy ledger closes (|E residual| ≤ 25 % of max_t E|H(X_t)|)"


def _pct(confidence):
    return f"{100 * confidence:g} %"


def _g(v, digits=3):
    return f"{float(v):.{digits}g}"


def causes(balance: dict) -> str:
    """The mean energy balance at one time, term by term."""
    s = balance
    return (f"mean energy balance at t = {_g(s['t'])}: stored {_g(s['stored'])} = "
            f"dissipated {_g(s['dissipated'])} + supplied {_g(s['supplied'])} + injected by "
            f"the noise {_g(s['injected'])} + martingale {_g(s['martingale'])} + numerical "
            f"residual {_g(s['residual'])}")


def finding_message(f: dict) -> str:
    """Why a ledger that does not close is a finding
    ([`ledger_finding`][sphnn.energy.ledger_finding])."""
    defect = f["structure_defect"]
    cause = (f"the structure is wrong on the visited states: {defect}" if defect else
             "the structure (J skew, R ⪰ 0 on the visited states: check with "
             "system.validate(traj.x.reshape(-1, n))) or the scheme is wrong (a step too coarse: "
             "use a smaller dt or a structure-preserving scheme such as midpoint or "
             "discrete_gradient)")
    return (f"The energy ledger does not close: its numerical residual |E residual| reaches "
            f"{_g(f['residual'])} at t = {_g(f['t'])}, {100 * f['ratio']:.3g} % of the energy "
            f"scale max_t E|H(X_t)| = {_g(f['scale'])}, so it is a finding, not a rounding "
            f"term: {cause}. No residual is forgiven in the verdict below.")


def ledger_finding(system, traj, ledger, atol: float = 0.0,
                   threshold: float = RESIDUAL_FINDING) -> dict | None:
    """``None`` when the ledger's numerical residual is small; else a finding:
    ``ratio`` = ``max_t |E residual_t| / max_t E|H(X_t)|`` above ``threshold``
    (Euler–Maruyama on a damped oscillator at ``dt = 0.01``: about 0.05),
    the time it peaks, the structural defect found on the visited states (J
    not skew, R not PSD, via [`PHS.validate`][sphnn.PHS.validate]) if any, and a ``message``
    saying that the structure or the scheme is wrong."""
    f = residual_finding(system, traj, ledger, atol, threshold)
    if f is None:
        return None
    return {**f, "message": finding_message(f)}


def strong(r: PassivityReport, facts: dict) -> str:
    d, conf = r.details, r.confidence
    P, margin, allow_max = d["n_paths"], r.margin, d["allowance_max"]
    lo, hi = d["fraction_ci"]
    if d["n_violating"] == 0:
        return (
            f"Strongly passive on all {P} simulated paths: the stored energy H(X_t) − H(X_0) "
            f"never exceeded the energy supplied through the control port (largest excess "
            f"beyond the path's numerical energy error {_g(margin)}; that error ≤ "
            f"{_g(allow_max)}). With {P} paths the "
            f"fraction of violating paths is below {_g(hi)} ({_pct(conf)} "
            f"confidence).")
    verdict = (
        f"Not strongly passive: {d['n_violating']} of {P} paths "
        f"({100 * d['fraction_violating']:.1f} %, "
        f"{_pct(conf)} interval [{100 * lo:.1f} %, {100 * hi:.1f} %]) store more "
        f"energy than was supplied through the control port. Worst excess {_g(margin)} "
        f"at t = {_g(d['worst_time'])} (path {d['worst_path']}); first violation at "
        f"t = {_g(d['first_violation_time'])} "
        f"(path {d['first_violation_path']}). {causes(facts['balance'])}.")
    if facts["structure_noise"]:
        verdict += (" The structure driver Z = t + ε_S W reverses the sign of the "
                    "dissipation −∫∇HᵀR∇H δZ along single paths (paper eq. (31)), so "
                    "pathwise passivity fails even though R ⪰ 0.")
    return verdict


def weak(r: PassivityReport, facts: dict) -> str:
    conf, P = r.confidence, facts["n_paths"]
    ci = facts["ci"]
    band = f"{_pct(conf)} band [{_g(ci[0])}, {_g(ci[1])}]"
    if r.holds is True:
        return (
            f"Weakly passive ({_pct(conf)} confidence, {P} paths): on average the "
            f"system never stored more energy than it was supplied; the largest expected "
            f"excess E[ΔH − supply] is {_g(r.margin)} ({band}) at t = {_g(facts['t_worst'])}.")
    if r.holds is False:
        when = ("at every saved time" if facts["n_violated"] == facts["n_times"] else
                f"at {facts['n_violated']} of {facts['n_times']} saved times, between "
                f"t = {_g(facts['violated_from'])} and t = {_g(facts['violated_to'])}")
        return (
            f"Not weakly passive: the expected stored energy E[H(X_t) − H(X_0)] exceeds the "
            f"expected supply with {_pct(conf)} confidence {when}. The expected "
            f"excess E[ΔH − supply] reaches {_g(r.margin)} ({band}) at "
            f"t = {_g(facts['t_worst'])}. {causes(facts['balance'])}.")
    return (
        f"Inconclusive: the {_pct(conf)} band of the expected excess "
        f"E[ΔH − supply] straddles zero (largest mean {_g(r.margin)}, {band}; numerical "
        f"allowance {_g(facts['allowance'])}). Simulate more paths than {P}"
        + (" or use a structure-preserving scheme (midpoint, discrete_gradient) to shrink "
           "the numerical allowance" if facts["allowance"] > 10 * facts["atol"] else "")
        + " to decide.")


def msp(r: PassivityReport, facts: dict) -> str:
    d = r.details
    r_ok, coiso_ok, drift_ok, emp_ok = (facts["r_ok"], facts["coiso_ok"], facts["drift_ok"],
                                        facts["emp_ok"])
    drift_max, inj_max, trace_max = (d["drift_of_V_max"], d["energy_injection_max"],
                                     d["ito_trace_term_max"])
    structural = [
        f"R ⪰ 0 {'holds' if r_ok else 'FAILS'} (min eigenvalue {_g(d['r_min_eigenvalue'])})",
        f"the noise is {'coisotropic' if coiso_ok else 'NOT coisotropic'} "
        f"(max |∇HᵀB| = {_g(d['coisotropy_residual_max'])}, max cosine "
        f"{_g(d['coisotropy_cosine_max'])})",
    ]
    emp = {True: "E V_t stays below E V_0", False: "E V_t rises above E V_0",
           None: "the empirical check of E V_t is inconclusive"}[emp_ok]
    if r.holds:
        return (
            f"Mean-square passive: {structural[0]}, {structural[1]}, and V_t = H(X_t) − ∫uᵀy ds "
            f"is a supermartingale: its drift LH − yᵀu is at most {_g(drift_max)} on the "
            f"{d['n_states']} visited states checked ({emp}). The Itô term ½tr(ΣΣᵀ∇²H) (up to "
            f"{_g(trace_max)}) is offset by the Itô correction ∇Hᵀc (down to "
            f"{_g(facts['correction_min'])}), so the noise injects no energy "
            f"(at most {_g(inj_max)}).")
    verdict = f"Not mean-square passive: {structural[0]}; {structural[1]}."
    reading = "Itô" if d["convention"] == "ito" else "Stratonovich"
    margin, ci = d["empirical_EV_excess"], d["empirical_EV_ci"]
    if r_ok and coiso_ok and not drift_ok:
        verdict += (
            f" These are the paper's sufficient conditions, but they do not suffice: read "
            f"in the {reading} sense the noise injects energy at rate "
            f"∇Hᵀc + ½tr(ΣΣᵀ∇²H) up to {_g(inj_max)} (mean {_g(d['energy_injection_mean'])}; "
            f"the Itô trace "
            f"term alone up to {_g(trace_max)}), which coisotropy does not remove, so "
            f"V_t = H(X_t) − ∫uᵀy ds is not a supermartingale (drift up to {_g(drift_max)}; "
            f"{emp}, E[V_t − V_0] = {_g(margin)}, band [{_g(ci[0])}, "
            f"{_g(ci[1])}]). A coisotropic noise read in the Stratonovich sense keeps "
            f"H's pathwise balance instead.")
    elif drift_ok and emp_ok is not False:
        verdict += (f" V_t is nevertheless a supermartingale (drift ≤ {_g(drift_max)}): the "
                    f"system is weakly passive with supply ∫uᵀy ds, but not MSP as defined.")
    else:
        verdict += (f" The energy injected by the noise (up to {_g(inj_max)} per unit time) "
                    f"outweighs the dissipation: the drift of V_t reaches {_g(drift_max)}; "
                    f"{emp} (E[V_t − V_0] = {_g(margin)}).")
    return verdict


def discrete(r: PassivityReport, facts: dict) -> str:
    d, conf = r.details, r.confidence
    h, P, steps, k = d["h"], d["n_paths"], d["n_steps"], d["worst_step"]
    ci = r.ci
    band = f"{_pct(conf)} band [{_g(ci[0])}, {_g(ci[1])}]"
    if r.holds is True:
        return (
            f"Passive as a discrete-time system (eq. (36), h = {_g(h)}, {P} paths): "
            f"in every one of the {steps} steps the expected energy increase stayed "
            f"below the expected supply h E[yᵀu]; the largest expected step excess is "
            f"{_g(r.margin)} ({band}) at step {k} (t = {_g(d['worst_time'])}).")
    if r.holds is False:
        kw = facts["worst_flagged_step"]
        return (
            f"Not passive as a discrete-time system (eq. (36), h = {_g(h)}): in "
            f"{d['n_steps_violated']} of {steps} steps the expected energy increase "
            f"E[ΔH^k] exceeds the expected supply h E[(y^k)ᵀu^k] with "
            f"{_pct(conf)} confidence, first at step {d['first_violation_step']} "
            f"(t = {_g(d['first_violation_time'])}); the "
            f"worst of these steps is {kw} (t = {_g(facts['worst_flagged_time'])}), excess "
            f"{_g(facts['worst_flagged_excess'])} per step. "
            f"{causes(facts['balance'])}.")
    return (
        f"Inconclusive (discrete passivity, h = {_g(h)}): no step shows a significant "
        f"energy excess, but the {_pct(conf)} band of some step excess "
        f"straddles zero (largest mean {_g(r.margin)}, {band}); simulate more than {P} paths.")


def msp_monotone(r: PassivityReport, facts: dict) -> str:
    d = r.details
    B, P = d["blocks"], d["n_paths"]
    a, b, mean_k, hi_k, allow_k = facts["worst"]
    where = f"[{a:.3g}, {b:.3g}]"
    if r.holds is False:
        fa, fb, mean_f, lo_f, hi_f, allow_f = facts["first"]
        return (f"E V_t is not monotone: it rises significantly on {d['n_rising_blocks']} of "
                f"{B} blocks, first on [{fa:.3g}, "
                f"{fb:.3g}] (mean increase {mean_f:.3g}, band "
                f"[{lo_f:.3g}, {hi_f:.3g}] above the allowance "
                f"{allow_f:.3g}); E V_t climbs {d['largest_rise_of_EV']:.3g} above its running "
                "minimum, so V_t = H(X_t) − ∫uᵀy ds is not a supermartingale.")
    if r.holds:
        t0, t1 = facts["span"]
        return (f"E V_t is non-increasing at {100 * r.confidence:g} % confidence on all "
                f"{B} blocks of [{t0:.3g}, {t1:.3g}] (largest block increase "
                f"{mean_k:.3g} on {where}, within the allowance {allow_k:.3g}).")
    return (f"Inconclusive: no block of E V_t rises significantly, but the band of "
            f"block {where} (mean {mean_k:.3g}, upper {hi_k:.3g}) straddles the "
            f"allowance {allow_k:.3g}; simulate more paths than {P} to decide.")


def streamed_weak(r: PassivityReport, facts: dict) -> str:
    d = r.details
    P, ci, margin = d["n_paths"], r.ci, r.margin
    pct = f"{100 * r.confidence:g} %"
    band = f"{pct} band [{ci[0]:.3g}, {ci[1]:.3g}]"
    if r.holds is True:
        return (f"Weakly passive ({pct} confidence, {P} paths, streamed): on average the "
                f"system never stored more energy than it was supplied; the largest expected "
                f"excess E[ΔH − supply] is {margin:.3g} ({band}) at t = {facts['t_worst']:.3g}.")
    if r.holds is False:
        return (f"Not weakly passive ({P} paths, streamed): the expected excess "
                f"E[ΔH − supply] exceeds the allowance with {pct} confidence at "
                f"{d['n_times_violated']} of {d['n_times']} saved times; it reaches "
                f"{margin:.3g} ({band}) at t = {facts['t_worst']:.3g}.")
    return (f"Inconclusive ({P} paths, streamed): the {pct} band of the expected "
            f"excess straddles the allowance (largest mean {margin:.3g}, {band}); "
            "simulate more paths to decide.")


_RENDERERS = {"strong": strong, "weak": weak, "msp": msp, "discrete": discrete,
              "msp-monotone": msp_monotone}


def render(r: PassivityReport, facts: dict) -> str:
    """The verdict of a report of kind ``r.kind``."""
    return _RENDERERS[r.kind](r, facts)
