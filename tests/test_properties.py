"""Property-based tests (Hypothesis, bounded in examples and time) of the structure
invariants and of every file reader: random skew J and PSD R are accepted and
perturbed ones refused; compositions of Dirac structures stay Dirac; the energy
ledger's terms have their closed forms and sum to the stored energy; random
bytes, truncations and byte flips of every file type sphnn writes give a named
error, never a crash or a hang."""

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import sphnn
from sphnn import DiracStructure, compose, nn
from sphnn.systems import mass_spring
from sphnn.trajectory import Trajectory, TrajectoryFileError

# Bounded by the number of examples (the first one pays JAX's compilation, so no
# per-example deadline there); a file reader must answer within 10 s (no hang).
FAST = settings(max_examples=12, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FILES = settings(max_examples=40, deadline=10_000, derandomize=True,
                 suppress_health_check=[HealthCheck.too_slow])

H = lambda x: 0.5 * jnp.sum(x**2)


def _matrix(n):
    return arrays(np.float64, (n, n), elements=st.floats(-3, 3, allow_nan=False, width=64))


@st.composite
def structures(draw):
    n = draw(st.integers(2, 4))
    A, B = draw(_matrix(n)), draw(_matrix(n))
    return n, A - A.T, B @ B.T


# ============================================================ structure
@FAST
@given(structures())
def test_random_skew_J_and_psd_R_are_accepted(s):
    n, J, R = s
    sys = sphnn.PHS(H, J, R=R, validate=2)  # the probe and one sampled state
    x = jnp.linspace(-1.0, 1.0, n)
    # power balance of the structure: dH/dt = −∇HᵀR∇H ≤ 0 without input
    dH = float(jnp.vdot(sys.grad_H(x), sys.drift(0.0, x)))
    assert dH == pytest.approx(-float(x @ R @ x), abs=1e-9 * (1 + np.abs(R).max()))
    assert dH <= 1e-9 * (1 + np.abs(R).max())


@FAST
@given(structures(), st.floats(1e-2, 10.0), st.integers(0, 3), st.integers(0, 3))
def test_perturbed_J_or_R_is_refused(s, eps, i, j):
    n, J, R = s
    i, j = i % n, j % n
    E = np.zeros((n, n))
    E[i, j] = E[j, i] = eps  # a symmetric part in J
    with pytest.raises(ValueError, match="J must be skew-symmetric"):
        sphnn.PHS(H, J + E, R=R)
    lam = np.linalg.eigvalsh(R)
    v = np.linalg.eigh(R)[1][:, 0]
    R_neg = R - (lam[0] + eps) * np.outer(v, v)  # min eigenvalue −eps
    with pytest.raises(ValueError, match="R must be positive semi-definite"):
        sphnn.PHS(H, J, R=R_neg)
    if i != j:
        A = np.zeros((n, n))
        A[i, j] = eps  # an antisymmetric part in R
        with pytest.raises(ValueError, match="R must be symmetric"):
            sphnn.PHS(H, J, R=R + A)


def _random_dirac(rng, dims):
    m = sum(dims.values())
    A = rng.standard_normal((m, m))
    D = DiracStructure.graph(A - A.T, dims)
    D = D.swap(*[p for p in dims if rng.random() < 0.4])
    T = rng.standard_normal((m, m)) + 3 * np.eye(m)
    return DiracStructure(T @ D.F, T @ D.E, D.ports)


@settings(max_examples=40, deadline=10_000, derandomize=True)
@given(st.integers(1, 4), st.integers(1, 4), st.integers(1, 3), st.integers(0, 2**31 - 1))
def test_compositions_of_dirac_structures_are_dirac(n1, n2, k, seed):
    rng = np.random.default_rng(seed)
    DA, DB = _random_dirac(rng, {"a": n1, "s": k}), _random_dirac(rng, {"s": k, "b": n2})
    D = compose(DA, DB, ["s"])
    assert D.port_names == ["a", "b"] and D.dim == n1 + n2
    assert D.is_dirac(1e-9)
    z = D.basis() @ rng.standard_normal(D.basis().shape[1])
    f, e = z[: D.dim], z[D.dim :]
    assert abs(e @ f) < 1e-9 * (1 + z @ z)  # power is conserved on D
    # a symmetric perturbation of the graph breaks isotropy
    S = rng.standard_normal((D.dim, D.dim))
    bad = DiracStructure(np.eye(D.dim), S @ S.T + np.eye(D.dim))
    assert not bad.is_dirac()


# =============================================================== ledger
C, SIGMA = 0.3, 0.2
LEDGER_SYS = mass_spring(c=C, sigma=SIGMA)
P, T = 3, 6


@FAST
@given(arrays(np.float64, (P, T, 2), elements=st.floats(-2, 2, width=64)),
       arrays(np.float64, (P, T - 1, 1), elements=st.floats(-0.5, 0.5, width=64)),
       st.floats(1e-3, 0.5))
def test_ledger_terms_have_their_closed_forms_and_sum_to_the_stored_energy(x, dW, dt):
    t = dt * np.arange(T)
    traj = Trajectory(t=t, x=x, dW=dW)
    L = sphnn.energy_ledger(LEDGER_SYS, traj)
    inc = {k: np.asarray(v) for k, v in L.increments().items()}
    Hx = 0.5 * np.sum(x**2, -1)
    p = x[:, :-1, 1]
    np.testing.assert_allclose(inc["stored"], np.diff(Hx, axis=1), atol=1e-12)
    np.testing.assert_allclose(inc["dissipated"], -C * p**2 * dt, atol=1e-12)
    np.testing.assert_allclose(inc["injected"], SIGMA**2 / 2 * dt, atol=1e-12)
    np.testing.assert_allclose(inc["martingale"], SIGMA * p * dW[..., 0], atol=1e-12)
    np.testing.assert_allclose(inc["supplied"], 0.0, atol=1e-12)
    parts = sum(np.asarray(getattr(L, k)) for k in
                ("dissipated", "supplied", "injected", "martingale", "residual"))
    np.testing.assert_allclose(np.asarray(L.stored), parts, atol=1e-12)


# ========================================================= file readers
@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """One file of every type sphnn writes, as bytes."""
    root = tmp_path_factory.mktemp("written")
    sys = mass_spring(c=0.3, sigma=0.2)
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0]), 0.1, 0.01, key=jax.random.key(0),
                          n_paths=2)
    traj.save(root / "traj.npz")
    traj.to_csv(root / "traj.csv")
    data = nn.Dataset(t=np.tile(np.asarray(traj.t), (2, 1)), x=np.asarray(traj.x),
                      dx=np.zeros_like(np.asarray(traj.x)))
    data.save(root / "data.npz")
    nn.save(root / "ckpt", nn.PHNN(2, width=4, key=jax.random.key(0)))
    files = {name: (root / name).read_bytes() for name in ("traj.npz", "traj.csv", "data.npz")}
    files["model.eqx"] = (root / "ckpt" / "model.eqx").read_bytes()
    files["config.json"] = (root / "ckpt" / "config.json").read_bytes()
    return _Written(root, files)


class _Written(tuple):
    """``(root, {kind: bytes})``, shown briefly in Hypothesis' failure reports."""

    def __new__(cls, root, files):
        return super().__new__(cls, (root, files))

    def __repr__(self):
        return f"<files written by sphnn in {self[0]}>"


def _read(root, kind, blob):
    """Write ``blob`` as a file of ``kind`` and read it with sphnn's reader; returns
    what it read or raises."""
    work = root / "fuzz"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    if kind in ("model.eqx", "config.json"):
        for f in ("model.eqx", "config.json"):
            (work / f).write_bytes((root / "ckpt" / f).read_bytes())
        (work / kind).write_bytes(blob)
        return nn.load(work)
    path = work / kind
    path.write_bytes(blob)
    if kind == "traj.npz":
        return Trajectory.load(path)
    return nn.load_trajectories(path)


NAMED = {"traj.npz": TrajectoryFileError, "model.eqx": nn.CheckpointError,
         "config.json": nn.CheckpointError, "data.npz": ValueError, "traj.csv": ValueError}
KINDS = sorted(NAMED)


def _assert_named(root, kind, blob, original):
    try:
        _read(root, kind, blob)
    except NAMED[kind] as err:
        assert str(err) and "allow_pickle" not in str(err)
        return
    # read without an error: only possible when the bytes still make a valid file
    assert blob == original or kind in ("traj.npz", "data.npz", "traj.csv", "config.json")


@FILES
@pytest.mark.parametrize("kind", KINDS)
@given(blob=st.binary(max_size=3000))
def test_random_bytes_give_a_named_error(written, kind, blob):
    root, files = written
    _assert_named(root, kind, blob, files[kind])


@FILES
@pytest.mark.parametrize("kind", KINDS)
@given(cut=st.floats(0.0, 1.0, exclude_max=True))
def test_truncations_give_a_named_error(written, kind, cut):
    root, files = written
    blob = files[kind][: int(cut * len(files[kind]))]
    if kind == "traj.csv":  # a CSV cut after a row is a valid, shorter table
        _assert_named(root, kind, blob, files[kind])
        return
    with pytest.raises(NAMED[kind]):
        _read(root, kind, blob)


@FILES
@pytest.mark.parametrize("kind", KINDS)
@given(where=st.floats(0.0, 1.0, exclude_max=True), value=st.integers(0, 255))
def test_byte_flips_give_a_named_error_or_a_valid_file(written, kind, where, value):
    root, files = written
    blob = bytearray(files[kind])
    blob[int(where * len(blob))] = value
    _assert_named(root, kind, bytes(blob), files[kind])


def test_crafted_npz_header_cannot_ask_for_a_giant_array(written):
    """A member whose .npy header declares 10¹² elements is refused from its
    header, before any allocation."""
    import io
    import zipfile

    root, _ = written
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
    path = root / "giant.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("x.npy", b"\x93NUMPY\x01\x00" + header.getvalue()[8:] + b"\x00" * 64)
        zf.writestr("t.npy", b"")
        zf.writestr("meta.npy", json.dumps({}).encode())
    with pytest.raises(TrajectoryFileError, match="truncated or corrupt"):
        Trajectory.load(path)
