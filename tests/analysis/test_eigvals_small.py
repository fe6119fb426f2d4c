"""The compiled eigenvalue solver for small real matrices against LAPACK (numpy.linalg.eigvals,
dgeev): random matrices, matrices that exercise the balancing's permutations and scalings,
the bogie's A(V) over speeds and random designs; its eigenvectors and derivative against
numpy's solves and finite differences; the critical speeds it gives against those of the
LAPACK path."""

import numpy as np
import pytest
from test_crossing import RANDOM_PARAMETERS  # the same random designs

from rpb_opt.analysis import eigvals_small
from rpb_opt.analysis.crossing import SpeedRangeError
from rpb_opt.analysis.eigvals_small import AffineEigenvalues, compiled_available, eigvals
from rpb_opt.analysis.stability import KMH, _relevant, critical_speed_batch
from rpb_opt.config.bogie import load_bogie_config
from rpb_opt.models.bogie import system_from_config

CONFIGS = ("rpb_default.yaml", "roller_rig.yaml")


def _matched_error(got: np.ndarray, ref: np.ndarray) -> float:
    """Largest distance between the eigenvalues of ``got`` and ``ref`` matched one to one
    (each of ``ref`` in turn takes its nearest unmatched value of ``got``)."""
    left = list(got)
    worst = 0.0
    for z in ref:
        j = int(np.argmin(np.abs(np.array(left) - z)))
        worst = max(worst, abs(left.pop(j) - z))
    return worst


def _check(got: np.ndarray, ref: np.ndarray, rel: float) -> None:
    for g, r in zip(got.reshape(-1, got.shape[-1]), ref.reshape(-1, ref.shape[-1]), strict=True):
        scale = max(np.abs(r).max(), 1e-300)
        assert _matched_error(g, r) <= rel * scale, (g, r)
        # complex eigenvalues of a real matrix come in conjugate pairs
        assert _matched_error(g, np.conj(g)) <= rel * scale


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 14, 18, 25])
def test_random_matrices_have_lapacks_eigenvalues(n):
    assert compiled_available(n)  # a real compiled solver: without a C compiler this fails
    gen = np.random.default_rng(n)
    A = gen.standard_normal((300, n, n))
    _check(eigvals(A), np.linalg.eigvals(A), 1e-12)
    # badly scaled rows and columns (the balancing's scalings): D A D^-1, D over 1e-6..1e6
    d = np.exp(gen.uniform(np.log(1e-6), np.log(1e6), (300, n)))
    B = A * d[:, :, None] / d[:, None, :]
    _check(eigvals(B), np.linalg.eigvals(A), 1e-9)


def test_structured_matrices():
    gen = np.random.default_rng(5)
    n = 9
    cases = []
    # isolated eigenvalues (the balancing's permutations): zero rows and columns off the diagonal
    A = gen.standard_normal((n, n))
    A[2, [j for j in range(n) if j != 2]] = 0.0
    A[[i for i in range(n) if i != 6], 6] = 0.0
    cases.append(A)
    cases.append(np.triu(gen.standard_normal((n, n))))  # all isolated
    cases.append(np.diag(gen.standard_normal(n)))
    cases.append(np.zeros((n, n)))
    # companion matrix of a polynomial with known roots (real and complex pairs)
    roots = np.array([-1.0, -2.0, 3.0, -0.5 + 2j, -0.5 - 2j, 1j, -1j, 0.1 + 0.3j, 0.1 - 0.3j])
    c = np.real(np.poly(roots))
    C = np.zeros((n, n))
    C[0] = -c[1:]
    C[1:, :-1] = np.eye(n - 1)
    cases.append(C)
    got = eigvals(np.stack(cases))
    _check(got, np.linalg.eigvals(np.stack(cases)), 1e-12)
    _check(got[4][None], roots[None], 1e-10)
    # rotation generators: purely imaginary pairs +-i
    R = np.kron(np.eye(4), np.array([[0.0, 1.0], [-1.0, 0.0]]))
    _check(eigvals(R)[None], np.array([[1j, -1j] * 4]), 1e-14)
    # not finite: the LAPACK fallback, which refuses it as numpy does
    bad = np.eye(4)
    bad[1, 2] = np.nan
    with pytest.raises(np.linalg.LinAlgError):
        eigvals(bad)
    affine = AffineEigenvalues(np.stack([np.eye(4), bad]), np.zeros((2, 4, 4)))
    assert np.allclose(affine([0], [1.0]), 1.0)
    for call in (lambda: affine([0, 1], [1.0, 1.0]), lambda: affine.abscissa([1], [1.0], 0.0)):
        with pytest.raises(np.linalg.LinAlgError):
            call()


def _searched_both_ways(cfg, systems, monkeypatch):
    """The critical speeds of ``systems`` with the solver as it is, then on LAPACK (numpy),
    and the speed tolerance."""
    an = cfg.analysis
    rng = (an.speed_range_kmh[0] * KMH, an.speed_range_kmh[1] * KMH)
    tol = an.speed_tolerance_kmh * KMH
    got = critical_speed_batch(systems, rng, tol=tol, bracket_points=an.bracket_points)
    monkeypatch.setattr(eigvals_small, "COMPILED", False)
    ref = critical_speed_batch(systems, rng, tol=tol, bracket_points=an.bracket_points)
    return got, ref, tol


def test_matrices_whose_qr_iteration_does_not_converge_go_to_lapack(root, monkeypatch):
    """The solver built with one QR sweep per deflation window (instead of 30 max(10, n)): the
    matrices it cannot finish are reported and solved by LAPACK, the others are its own,
    and the bogie's solver and critical speeds give the LAPACK path's results."""
    limited = eigvals_small._library(9, ("-DRPB_QR_SWEEPS=0",))
    assert limited is not None
    A = np.random.default_rng(8).standard_normal((50, 9, 9))
    A[:5] = np.triu(A[:5])  # triangular: no sweep needed
    w = np.empty((50, 9), dtype=complex)
    info = np.empty(50, dtype=np.intc)
    limited.eigvals_batch(50, A.ctypes.data, w.ctypes.data, info.ctypes.data)
    assert np.all(info[:5] == 0) and np.all(info[5:] != 0)
    full = eigvals(A)
    build = eigvals_small._library
    monkeypatch.setattr(eigvals_small, "_library", lambda n: build(n, ("-DRPB_QR_SWEEPS=0",)))
    got = eigvals(A)
    assert np.array_equal(got[5:], np.linalg.eigvals(A[5:]))
    assert np.array_equal(got[:5], full[:5])
    cfg, systems = _random_systems(root, "rpb_default.yaml", 12, 9)
    A0 = np.stack([s.affine_state_matrices()[0] for s in systems])
    A1 = np.stack([s.affine_state_matrices()[1] for s in systems])
    d, v = np.repeat(np.arange(len(systems)), 5), np.tile(np.linspace(5.0, 150.0, 5), 12)
    solver = AffineEigenvalues(A0, A1)
    assert solver.compiled
    lam = np.linalg.eigvals(solver.matrices(d, v))
    assert np.array_equal(solver(d, v), lam)
    assert np.array_equal(solver.abscissa(d, v, 1e-11), critical_abscissa(lam))
    got, ref, tol = _searched_both_ways(cfg, systems, monkeypatch)
    for g, r in zip(got, ref, strict=True):
        assert type(g) is type(r) and str(g) == str(r) if isinstance(r, Exception) else (
            g.bracket == r.bracket and abs(g.speed - r.speed) <= 1e-2 * tol)  # fmt: skip


def critical_abscissa(eigs):
    return np.where(_relevant(eigs), eigs.real, -np.inf).max(axis=-1)


def _random_systems(root, name, count, seed):
    cfg = load_bogie_config(root / "configs/bogie" / name)
    system = system_from_config(cfg)
    gen = np.random.default_rng(seed)
    out = [system]
    for _ in range(count - 1):
        scale = np.exp(gen.uniform(np.log(0.3), np.log(3.0), len(RANDOM_PARAMETERS)))
        values = {k: system.value(k) * f for k, f in zip(RANDOM_PARAMETERS, scale, strict=True)}
        out.append(system.with_values(values))
    return cfg, [s for s in out if len(s.state_names) == len(system.state_names)]


@pytest.mark.parametrize("name", CONFIGS)
def test_bogie_state_matrices_over_speed(root, name):
    """A(V) = A0 + A1/V of random designs at 30 speeds: the eigenvalues of LAPACK, the
    balancing kept per design giving the same numbers as balancing each matrix."""
    cfg, systems = _random_systems(root, name, 40, 3)
    A0 = np.stack([s.affine_state_matrices()[0] for s in systems])
    A1 = np.stack([s.affine_state_matrices()[1] for s in systems])
    assert np.count_nonzero(A1 - A1 * np.eye(A1.shape[-1])) == 0  # creep damping: diagonal
    speeds = np.linspace(5.0, 150.0, 30)
    d, v = np.repeat(np.arange(len(systems)), speeds.size), np.tile(speeds, len(systems))
    solver = AffineEigenvalues(A0, A1)
    got = solver(d, v)
    A = A0[d] + A1[d] / v[:, None, None]
    _check(got, np.linalg.eigvals(A), 1e-12)
    assert np.array_equal(got, eigvals(A))  # same numbers as balancing each matrix
    assert np.array_equal(solver(d[::-1], v[::-1]), got[::-1])  # and in any order
    # a dense A1 (no balancing kept): balanced matrix by matrix
    dense = AffineEigenvalues(A0, A1 + 1e-3 * np.abs(A1).max() * np.ones_like(A1))
    _check(dense(d, v), np.linalg.eigvals(dense.matrices(d, v)), 1e-12)
    lapack = AffineEigenvalues(A0, A1, compiled=False)
    assert not lapack.compiled and solver.compiled
    _check(lapack(d, v), got, 1e-12)
    # the spectral abscissa with structural zeros left out, as stability._relevant does
    ref = np.linalg.eigvals(A)
    radius = np.abs(ref).max(axis=-1)
    for neutral in (1e-11, 0.3):
        expect = np.where(np.abs(ref) > neutral * radius[:, None], ref.real, -np.inf).max(-1)
        for s in (solver, lapack):
            assert np.allclose(s.abscissa(d, v, neutral), expect, rtol=0, atol=1e-12 * radius)
    assert np.array_equal(solver.abscissa(d, v, 1e-11), critical_abscissa(got))
    # calls of every size on the same solver (its kept arrays grow): the same numbers
    assert np.array_equal(solver(d[:1], v[:1]), got[:1])
    assert solver(d[:0], v[:0]).shape == (0, A0.shape[-1]) and solver.abscissa([], [], 0).size == 0
    for call in (
        solver,
        lambda i, s: solver.abscissa(i, s, 0.0),
        lambda i, s: solver.vectors(i, s, s),
    ):
        for index in (-1, len(systems)):
            with pytest.raises(IndexError):
                call(np.array([0, index]), np.array([10.0, 10.0]))


@pytest.mark.parametrize("name", CONFIGS)
def test_crossing_vectors(root, name):
    """Eigenvectors and derivative of the least-damped eigenvalue: A x = lambda x, the
    derivative that of finite differences and of numpy's batched solves."""
    _, systems = _random_systems(root, name, 12, 8)
    A0 = np.stack([s.affine_state_matrices()[0] for s in systems])
    A1 = np.stack([s.affine_state_matrices()[1] for s in systems])
    solver, lapack = AffineEigenvalues(A0, A1), AffineEigenvalues(A0, A1, compiled=False)
    d = np.arange(len(systems))
    v = np.linspace(20.0, 120.0, d.size)
    eigs = solver(d, v)
    lam = eigs[d, np.argmax(np.where(_relevant(eigs), eigs.real, -np.inf), axis=1)]
    x, dlam, ok = solver.vectors(d, v, lam)
    xr, dlr, okr = lapack.vectors(d, v, lam)
    assert ok.all() and okr.all()
    A = solver.matrices(d, v)
    for k in d:
        assert np.linalg.norm(A[k] @ x[k] - lam[k] * x[k]) < 1e-9 * np.linalg.norm(A[k])
        assert abs(np.vdot(xr[k], x[k])) == pytest.approx(1.0, abs=1e-9)  # the same vector
        h = 1e-4 * v[k]
        ev = [solver(d[k : k + 1], np.array([v[k] + s]))[0] for s in (-h, h)]
        pick = [e[np.argmin(np.abs(e - lam[k]))] for e in ev]
        fd = (pick[1] - pick[0]) / (2 * h)
        # truncation error of the central difference, and the eigenvalues' rounding over h
        rounding = 1e-13 * np.abs(eigs[k]).max() / h
        assert abs(dlam[k] - fd) < 1e-5 * abs(fd) + rounding
    # the same formula by numpy's solves: rounding apart, which a nearly double (real)
    # eigenvalue amplifies by its condition 1 / |y^H x|
    assert np.allclose(dlam, dlr, rtol=1e-6, atol=0)
    assert np.median(np.abs(dlam - dlr) / np.abs(dlr)) < 1e-12
    # an exactly singular shifted matrix is reported, not returned
    zero = AffineEigenvalues(np.zeros((1, 4, 4)), np.zeros((1, 4, 4)))
    assert not zero.vectors(np.zeros(1, int), np.ones(1), np.array([-1e-10 + 0j]))[2][0]


@pytest.mark.parametrize("name", CONFIGS)
def test_critical_speeds_are_those_of_the_lapack_path(root, name, monkeypatch):
    """The whole search (scan, Newton, mode) with the compiled solver and with LAPACK over
    random designs: the same verdicts, messages, brackets and modes, the speed within a
    small fraction of the tolerance."""
    cfg, systems = _random_systems(root, name, 200, 41)
    got, ref, tol = _searched_both_ways(cfg, systems, monkeypatch)
    kinds = set()
    for g, r in zip(got, ref, strict=True):
        if isinstance(r, SpeedRangeError):
            assert isinstance(g, SpeedRangeError) and str(g) == str(r) and g.stable is r.stable
            kinds.add("stable" if r.stable else "unstable")
            continue
        assert g.bracket == r.bracket and g.mode.kind == r.mode.kind
        assert g.evaluations == r.evaluations
        assert abs(g.speed - r.speed) <= 1e-2 * tol
        assert abs(g.mode.eigenvalue - r.mode.eigenvalue) <= 1e-6 * abs(r.mode.eigenvalue)
        kinds.add("crossing")
    assert "crossing" in kinds and len(kinds) >= 2, kinds
