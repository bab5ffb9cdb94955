"""calculus.py: Itô corrections (single and correlated drivers), Itô ↔
Stratonovich conversion, the generator LH and the coisotropy residual, each
against a formula derived by hand in the test.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn.systems import mass_spring, stochastic_rotation

J2 = sphnn.canonical_J(1)
STATES = jnp.array([[1.0, 0.0], [0.3, -0.7], [-2.0, 1.5], [0.0, 0.0]])


def each(f, xs=STATES):
    """``f`` at every state, compiled once (eager autodiff per state is slow)."""
    return jax.jit(jax.vmap(f))(xs)


# ------------------------------------------------------- Itô corrections
@pytest.mark.parametrize("c", [0.3, 0.8, 2.0])
def test_rotation_ito_correction(c):
    corr = sphnn.ito_correction(stochastic_rotation(c))
    np.testing.assert_allclose(each(corr), -0.5 * c**2 * STATES, rtol=1e-13, atol=1e-15)


def test_rotation_ito_drift_is_Jx_minus_half_c2x():
    c = 0.8
    strat = stochastic_rotation(c)
    ito = strat.to_ito()
    assert ito.convention == "ito"
    expected = STATES @ J2.T - 0.5 * c**2 * STATES
    tol = dict(rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(each(lambda x: strat.drift(0.0, x)), expected, **tol)
    np.testing.assert_allclose(each(lambda x: ito.drift(0.0, x)), expected, **tol)
    # The Itô form carries the correction in its declared drift and needs none.
    np.testing.assert_allclose(each(lambda x: ito.declared_drift(0.0, x)), expected, **tol)
    np.testing.assert_allclose(each(sphnn.ito_correction(ito)), 0.0)
    np.testing.assert_allclose(each(lambda x: strat.stratonovich_drift(0.0, x)),
                               STATES @ J2.T, **tol)


def test_rotation_read_in_ito_sense_has_no_correction():
    sys = stochastic_rotation(0.8, convention="ito")
    tol = dict(rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(each(lambda x: sys.drift(0.0, x)), STATES @ J2.T, **tol)
    np.testing.assert_allclose(each(lambda x: sys.stratonovich_drift(0.0, x)),
                               STATES @ J2.T + 0.32 * STATES, **tol)


def _gbm(r=0.5, s=0.6, convention="ito"):
    return sphnn.PHS(lambda x: 0.5 * x[0] ** 2, jnp.zeros((1, 1)), R=jnp.array([[r]]),
                     noise=lambda x: s * x[:, None], convention=convention, state_dim=1)


@pytest.mark.parametrize("make", [lambda: stochastic_rotation(0.8), lambda: _gbm()],
                         ids=["stratonovich-rotation", "ito-gbm"])
def test_conversion_round_trip_keeps_ito_drift(make):
    sys = make()
    forms = [sys.to_ito(), sys.to_stratonovich(), sys.to_ito().to_stratonovich(),
             sys.to_stratonovich().to_ito()]
    xs = STATES[:3, : sys.state_dim]

    def drifts(x):
        return jnp.stack([f.drift(0.0, x) for f in forms]), jnp.stack(
            [f.stratonovich_drift(0.0, x) for f in forms])

    b, f = each(drifts, xs)
    tol = dict(rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(b, jnp.broadcast_to(each(lambda x: sys.drift(0.0, x), xs)[:, None],
                                                   b.shape), **tol)
    np.testing.assert_allclose(
        f, jnp.broadcast_to(each(lambda x: sys.stratonovich_drift(0.0, x), xs)[:, None], f.shape),
        **tol)
    assert [g.convention for g in forms] == ["ito", "stratonovich", "stratonovich", "ito"]


def test_gbm_stratonovich_form():
    # dX = −rX dt + sX dW (Itô) = (−r − s²/2) X dt + sX ∘ dW.
    r, s = 0.5, 0.6
    strat = _gbm(r, s).to_stratonovich()
    x = jnp.array([2.0])
    np.testing.assert_allclose(strat.declared_drift(0.0, x), (-r - 0.5 * s**2) * x, rtol=1e-14)
    np.testing.assert_allclose(strat.drift(0.0, x), -r * x, rtol=1e-14)


def _linear_correlated(convention, eps_s=0.4, eps_c=0.0, rho=(0.6, -0.3, 0.25)):
    """n = 2, H = ½xᵀQx, V_S = (J − R)Qx = A x, Σ(x) = [S1 x, S2 x] (two columns),
    correlation C over [structure, (control), Σ1, Σ2] with off-diagonal ρ."""
    Q = jnp.array([[2.0, 0.3], [0.3, 1.0]])
    R = jnp.diag(jnp.array([0.0, 0.5]))
    S1 = jnp.array([[0.0, 0.4], [-0.4, 0.1]])
    S2 = jnp.array([[0.2, 0.0], [0.3, -0.1]])
    G = jnp.array([[0.0], [1.0]])
    A = (J2 - R) @ Q
    M = 3 + (1 if eps_c else 0)
    C = np.eye(M)
    C[0, -2] = C[-2, 0] = rho[0]  # structure ~ Σ1
    C[-2, -1] = C[-1, -2] = rho[1]  # Σ1 ~ Σ2
    C[0, -1] = C[-1, 0] = rho[2]  # structure ~ Σ2
    if eps_c:
        C[0, 1] = C[1, 0] = 0.5  # structure ~ control driver
    sys = sphnn.PHS(lambda x: 0.5 * x @ Q @ x, J2, R=R, G=G if eps_c else None,
                    noise=lambda x: jnp.stack([S1 @ x, S2 @ x], axis=1),
                    convention=convention, structure_noise=eps_s, control_noise=eps_c,
                    correlation=C, state_dim=2)
    return sys, A, S1, S2, G, jnp.asarray(C)


def test_correlated_drivers_correction_by_hand():
    # Every column is linear, B_k(x) = K_k x, so D B_k = K_k and
    # c(x) = ½ Σ_{k,l} C_kl K_k K_l x over all (Stratonovich) columns.
    eps = 0.4
    sys, A, S1, S2, _, C = _linear_correlated("stratonovich", eps)
    K = [eps * A, S1, S2]
    T = 0.5 * sum(C[k, l] * K[k] @ K[l] for k in range(3) for l in range(3))
    tol = dict(rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(each(sphnn.ito_correction(sys)), STATES @ T.T, **tol)
    np.testing.assert_allclose(each(lambda x: sys.drift(0.0, x)), STATES @ (A + T).T, **tol)
    # The correlation matters: with C = I the result differs.
    plain = 0.5 * sum(Kk @ Kk for Kk in K)
    assert float(jnp.max(jnp.abs(T - plain))) > 1e-2


def test_correlated_drivers_ito_noise_only_structure_column_corrected():
    # Σ read in the Itô sense: only the (always Stratonovich) structure column
    # is corrected, but it sees the cross-variation with both Σ columns.
    eps = 0.4
    sys, A, S1, S2, _, C = _linear_correlated("ito", eps)
    K = [eps * A, S1, S2]
    T = 0.5 * sum(C[0, l] * K[0] @ K[l] for l in range(3))
    np.testing.assert_allclose(each(sphnn.ito_correction(sys)), STATES @ T.T, rtol=1e-13,
                               atol=1e-15)


def test_correlated_control_driver_enters_cross_variation():
    # Control column ε_C G u is constant in x (u held over the step): D B_c = 0,
    # but it enters the structure column's correction through C_{S,c}.
    eps, eps_c = 0.4, 0.7
    sys, A, S1, S2, G, C = _linear_correlated("stratonovich", eps, eps_c)
    u = jnp.array([1.5])
    K = [eps * A, jnp.zeros((2, 2)), S1, S2]

    def by_hand(x):
        B = [K[0] @ x, eps_c * G[:, 0] * u[0], S1 @ x, S2 @ x]
        return 0.5 * sum(C[k, l] * K[k] @ B[l] for k in range(4) for l in range(4))

    corr = sphnn.ito_correction(sys)
    np.testing.assert_allclose(each(lambda x: corr(x, u)), each(by_hand), rtol=1e-13, atol=1e-15)


def test_conversion_refused_when_correction_depends_on_u():
    # Σ correlated with the control driver: the correction holds (DΣ)(ε_C G u),
    # which a drift x -> a(x) cannot carry; drift() itself handles it.
    S1 = jnp.array([[0.0, 0.4], [-0.4, 0.1]])
    kw = dict(G=jnp.array([[0.0], [1.0]]), noise=lambda x: (S1 @ x)[:, None],
              convention="stratonovich", control_noise=0.5, state_dim=2)
    coupled = sphnn.PHS(lambda x: 0.5 * x @ x, J2, correlation=[[1.0, 0.6], [0.6, 1.0]], **kw)
    with pytest.raises(ValueError, match="Σ is correlated with the control drivers"):
        coupled.to_ito()
    # Uncorrelated, the conversion keeps the Itô drift whatever u is.
    plain = sphnn.PHS(lambda x: 0.5 * x @ x, J2, **kw)
    x, u = jnp.array([1.0, 2.0]), jnp.array([3.0])
    np.testing.assert_allclose(plain.to_ito().drift(1.0, x, u), plain.drift(1.0, x, u),
                               rtol=1e-14)


def test_correlated_conversion_round_trip():
    sys, *_ = _linear_correlated("stratonovich")
    there, back = sys.to_ito(), sys.to_ito().to_stratonovich()
    b = each(lambda x: sys.drift(0.0, x))
    np.testing.assert_allclose(each(lambda x: there.drift(0.0, x)), b, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(each(lambda x: back.drift(0.0, x)), b, rtol=1e-13, atol=1e-15)


# ------------------------------------------------------------- generator
@pytest.mark.parametrize("c,sigma", [(0.3, 0.1), (1.0, 0.5), (0.0, 0.7)])
def test_mass_spring_generator(c, sigma):
    # m = k = 1: LH = −c p² + p u + σ²/2.
    L = sphnn.generator(mass_spring(c=c, sigma=sigma))
    p = STATES[:, 1]
    tol = dict(rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(each(lambda x: L(0.0, x)), -c * p**2 + sigma**2 / 2, **tol)
    np.testing.assert_allclose(each(lambda x: L(0.0, x, jnp.array([2.0]))),
                               -c * p**2 + 2.0 * p + sigma**2 / 2, **tol)


def test_generator_uses_default_forcing():
    # u = sin 3t enters LH = −c p² + p u + σ²/2 at the time asked.
    L = sphnn.generator(mass_spring(c=0.3, sigma=0.5, forcing="sin(3*t)"))
    p = STATES[:, 1]
    for t in (0.0, 0.4):
        np.testing.assert_allclose(each(lambda x, t=t: L(t, x)),
                                   -0.3 * p**2 + p * np.sin(3 * t) + 0.125, rtol=1e-13,
                                   atol=1e-15)


def test_generator_of_observable():
    # φ = q²: Lφ = 2q·p (no noise on q).
    L = sphnn.generator(mass_spring(c=0.3, sigma=0.5), lambda x: x[0] ** 2)
    np.testing.assert_allclose(each(lambda x: L(0.0, x)), 2 * STATES[:, 0] * STATES[:, 1],
                               rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("c", [0.5, 0.8])
def test_rotation_generator_strat_conserves_ito_injects(c):
    # Stratonovich: LH = −½c²|x|² + ½c²|Jx|² = 0; Itô: LH = c²|x|²/2 (SPEC §1).
    L_strat = sphnn.generator(stochastic_rotation(c))
    L_ito = sphnn.generator(stochastic_rotation(c, "ito"))
    np.testing.assert_allclose(each(lambda x: L_strat(0.0, x)), 0.0, atol=1e-14)
    np.testing.assert_allclose(each(lambda x: L_ito(0.0, x)),
                               0.5 * c**2 * jnp.sum(STATES**2, axis=1), rtol=1e-13, atol=1e-15)


def test_generator_trace_term_with_correlation():
    # Additive correlated noise: LH = ∇Hᵀb + ½ tr(Σ C Σᵀ Q), by hand.
    Q = jnp.array([[2.0, 0.5], [0.5, 1.0]])
    S = jnp.array([[0.3, 0.1], [0.0, 0.4]])
    C = jnp.array([[1.0, 0.7], [0.7, 1.0]])
    R = jnp.diag(jnp.array([0.1, 0.2]))
    sys = sphnn.PHS(lambda x: 0.5 * x @ Q @ x, J2, R=R, noise=S, correlation=C)
    E = STATES @ Q
    by_hand = jnp.einsum("ki,ij,kj->k", E, J2 - R, E) + 0.5 * jnp.trace(S @ C @ S.T @ Q)
    np.testing.assert_allclose(each(lambda x: sphnn.generator(sys)(0.0, x)), by_hand,
                               rtol=1e-13, atol=1e-15)


# ------------------------------------------------------------ coisotropy
def test_coisotropy_residual():
    rot, spring = stochastic_rotation(0.8), mass_spring(sigma=0.5)
    np.testing.assert_allclose(each(lambda x: sphnn.coisotropy_residual(rot, x)), 0.0,
                               atol=1e-15)
    np.testing.assert_allclose(each(lambda x: sphnn.coisotropy_residual(spring, x)),
                               0.5 * STATES[:, 1:], rtol=1e-14)
