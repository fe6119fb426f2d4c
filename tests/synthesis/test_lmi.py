"""Generic LMI building blocks against reference problems with known optima.

References: closed forms (scalar H-infinity state feedback, Lyapunov decay rate), scipy's
Riccati solver (LQR = optimal H2 state feedback), python-control's h2syn / hinfsyn (slycot
SB10HD / SB10AD) and norms, and the Riccati gamma test of Doyle, Glover, Khargonekar &
Francis (IEEE TAC 34(8), 1989) where hinfsyn's returned gamma is not the optimum.
"""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg

from rpb_opt.synthesis import lmi
from rpb_opt.synthesis.certificate import Certificate, LMICheck, check_definite


def sig(x: float, digits: int = 6) -> float:
    """x rounded to ``digits`` significant digits (the reference's printed precision)."""
    return float(f"{x:.{digits - 1}e}")


def regular_plant(seed: int, n: int = 3) -> control.StateSpace:
    """Random plant with full-rank process noise and state weighting, u and y scalar:
    x' = A x + [I 0] w + B2 u, z = [x; u], y = C2 x + [0 1] w (regular H2/H-inf problem)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    B2 = rng.normal(size=(n, 1))
    C2 = rng.normal(size=(1, n))
    B1 = np.hstack([np.eye(n), np.zeros((n, 1))])
    D21 = np.hstack([np.zeros((1, n)), [[1.0]]])
    C1 = np.vstack([np.eye(n), np.zeros((1, n))])
    D12 = np.vstack([np.zeros((n, 1)), [[1.0]]])
    B = np.hstack([B1, B2])
    C = np.vstack([C1, C2])
    D = np.block([[np.zeros((n + 1, n + 1)), D12], [D21, np.zeros((1, 1))]])
    return control.ss(A, B, C, D)


# ---------------------------------------------------------------------------------------
# closed forms
# ---------------------------------------------------------------------------------------


def test_scalar_hinf_state_feedback_analytic_optimum():
    """x' = -x + w + u, z = (x, u), u = k x: ||T_zw||_inf = sqrt(1 + k^2)/|k - 1| (peak at
    omega = 0), minimised at k = -1 with gamma = 1/sqrt(2)."""
    r = lmi.hinf_state_feedback([[-1.0]], [[1.0]], [[1.0]], [[1.0], [0.0]], [[0.0], [0.0]],
                                [[0.0], [1.0]])  # fmt: skip
    assert r.certificate.ok
    assert sig(r.value) == sig(1 / np.sqrt(2))
    assert r.K[0, 0] == pytest.approx(-1.0, abs=1e-3)
    k = r.K[0, 0]
    assert np.sqrt(1 + k * k) / abs(k - 1) == pytest.approx(r.value, rel=1e-6)


def test_h2_state_feedback_is_lqr():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    B2 = rng.normal(size=(3, 1))
    B1 = np.eye(3)
    C1 = np.vstack([np.eye(3), np.zeros((1, 3))])
    D12 = np.vstack([np.zeros((3, 1)), [[1.0]]])
    r = lmi.h2_state_feedback(A, B1, B2, C1, D12)
    P = scipy.linalg.solve_continuous_are(A, B2, np.eye(3), np.eye(1))
    assert r.certificate.ok
    assert sig(r.value) == sig(np.sqrt(np.trace(B1.T @ P @ B1)))
    np.testing.assert_allclose(r.K, -B2.T @ P, rtol=1e-4)


def test_decay_rate_equals_spectral_abscissa():
    """A^T P + P A + 2 a P < 0 has a solution iff a < -max Re eig(A) (Lyapunov)."""
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    a = lmi.max_decay_rate([A], rtol=1e-6)
    assert a == pytest.approx(-np.linalg.eigvals(A).real.max(), rel=1e-4)


# ---------------------------------------------------------------------------------------
# LMI regions: Chilali & Gahinet (1996), Thm 2.2 is exact for one matrix
# ---------------------------------------------------------------------------------------


def _matrix_with_poles(p: complex, seed: int = 0) -> np.ndarray:
    T = np.random.default_rng(seed).normal(size=(2, 2)) + 2 * np.eye(2)
    return T @ np.array([[p.real, p.imag], [-p.imag, p.real]]) @ np.linalg.inv(T)


@pytest.mark.parametrize(
    ("region", "inside"),
    [
        (lmi.Region.sector(50.0), True),  # poles -1 +/- 1j lie at 45 deg
        (lmi.Region.sector(40.0), False),
        (lmi.Region.disk(1.2, -1.0), True),  # |p + 1| = 1
        (lmi.Region.disk(0.9, -1.0), False),
        (lmi.Region.halfplane(0.9), True),
        (lmi.Region.halfplane(1.1), False),
    ],
)
def test_region_lmi_exact_for_one_matrix(region, inside):
    A = _matrix_with_poles(-1 + 1j)
    assert region.contains(np.linalg.eigvals(A)) is inside
    res = lmi.common_lyapunov([A], [region])
    assert res.certificate.ok is inside


def test_polytopic_state_feedback_holds_on_the_hull():
    """A common X makes K valid at every convex combination of the vertices, not only at them."""
    A1 = np.array([[0.0, 1.0], [1.0, -0.2]])
    A2 = np.array([[0.0, 1.0], [3.0, 0.4]])
    B = np.array([[0.0], [1.0]])
    regions = [lmi.Region.disk(20.0), lmi.Region.sector(45.0)]
    sf = lmi.PolytopicStateFeedback([A1, A2], [B, 1.5 * B], regions)
    r = sf.solve(alpha=1.0)
    assert r.ok and r.certificate.status == "optimal"
    assert r.gain_bound >= np.linalg.norm(r.K) * (1 - 1e-6)
    all_regions = [*regions, lmi.Region.halfplane(1.0)]
    for lam in np.linspace(0, 1, 11):
        Acl = (1 - lam) * (A1 + B @ r.K) + lam * (A2 + 1.5 * B @ r.K)
        for reg in all_regions:
            assert reg.contains(np.linalg.eigvals(Acl))
    # the same problem through SCS (first-order): an answer is either certified or flagged
    r2 = lmi.PolytopicStateFeedback([A1, A2], [B, 1.5 * B], regions, solver="scs").solve(1.0)
    assert r2.certificate.solver == "scs"
    assert r2.ok, [c.name for c in r2.certificate.failed]
    assert r2.gain_bound == pytest.approx(r.gain_bound, rel=1e-2)


# ---------------------------------------------------------------------------------------
# output feedback against python-control
# ---------------------------------------------------------------------------------------


def _doc_plant() -> control.StateSpace:
    """The example of python-control's hinfsyn docstring: G = 1/(s - 1), z = u, y = w + G u."""
    G = control.tf([1], [1, -1], inputs=["u"], outputs=["y"])
    P11 = control.tf([0], [1], inputs=["w"], outputs=["z"])
    P12 = control.tf([1], [1], inputs=["u"], outputs=["z"])
    P21 = control.tf([1], [1], inputs=["w"], outputs=["y"])
    return control.ss(control.interconnect([P11, P12, P21, G], inplist=["w", "u"],
                                           outlist=["z", "y"]))  # fmt: skip


@pytest.mark.parametrize("which", ["doc", 0, 4])
def test_hinf_output_feedback_matches_hinfsyn(which):
    Pss = _doc_plant() if which == "doc" else regular_plant(which)
    _, CL, gam, _ = control.hinfsyn(Pss, 1, 1)
    assert control.system_norm(CL, "inf") == pytest.approx(gam, rel=1e-6)  # reference consistent
    P = lmi.Plant.from_ss(Pss.A, Pss.B, Pss.C, Pss.D, 1, 1)
    r = lmi.hinf_output_feedback(P)
    assert r.certificate.ok
    assert sig(r.extra["lmi_optimum"]) == sig(gam)
    assert gam <= r.value <= gam * (1 + 1.01 * lmi.OF_BACKOFF)  # the backed-off bound
    cl = control.ss(*lmi.closed_loop(P, *r.controller))
    assert np.all(cl.poles().real < 0)
    achieved = control.system_norm(cl, "inf")
    assert gam * (1 - 1e-6) <= achieved <= r.value * (1 + 1e-7)
    assert r.extra["achieved"] == pytest.approx(achieved, rel=1e-6)


def test_hinf_output_feedback_matches_riccati_gamma():
    """A plant where hinfsyn's returned gamma (0.5165) is not the closed-loop norm of its own
    controller: the reference is the DGKF Riccati test (X, Y >= 0, rho(XY) < gamma^2)."""
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B1 = np.array([[0.0, 0.0], [1.0, 0.0]])
    B2 = np.array([[0.0], [1.0]])
    C1 = np.array([[1.0, 0.0], [0.0, 0.0]])
    C2 = np.array([[1.0, 0.0]])
    D12 = np.array([[0.0], [1.0]])
    D21 = np.array([[0.0, 1.0]])

    def are(A_, R, Q):
        n = A_.shape[0]
        T, Z, sdim = scipy.linalg.schur(np.block([[A_, -R], [-Q, -A_.T]]), sort="lhp")
        if sdim != n:
            return None
        return np.linalg.solve(Z[:n, :n].T, Z[n:, :n].T).T

    def admissible(g):
        X = are(A, B2 @ B2.T - B1 @ B1.T / g**2, C1.T @ C1)
        Y = are(A.T, C2.T @ C2 - C1.T @ C1 / g**2, B1 @ B1.T)
        if X is None or Y is None:
            return False
        if min(np.linalg.eigvalsh((X + X.T) / 2)[0], np.linalg.eigvalsh((Y + Y.T) / 2)[0]) < -1e-10:
            return False
        return np.abs(np.linalg.eigvals(X @ Y)).max() < g**2

    lo, hi = 0.1, 10.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if admissible(mid) else (mid, hi)
    P = lmi.Plant(A, B1, B2, C1, C2, np.zeros((2, 2)), D12, D21)
    r = lmi.hinf_output_feedback(P)
    assert r.certificate.ok
    assert sig(r.extra["lmi_optimum"]) == sig(hi)
    # the reconstructed controller: stable closed loop, achieved norm within the bound and a
    # well-conditioned controller state transformation (no pole far beyond the plant's)
    cl = control.ss(*lmi.closed_loop(P, *r.controller))
    assert np.all(cl.poles().real < 0)
    achieved = control.system_norm(cl, "inf")
    assert hi * (1 - 1e-6) <= achieved <= r.value * (1 + 1e-7) <= hi * (1 + 2 * lmi.OF_BACKOFF)
    assert r.extra["cond_N"] <= lmi.N_COND_MAX
    assert np.abs(np.linalg.eigvals(r.controller[0])).max() < 1e4


def test_output_feedback_singular_N_is_flagged_not_raised():
    """X = Y^-1 makes N = I - Y X singular: no controller, a failed check, no exception."""
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    P = lmi.Plant(A, np.eye(2), np.array([[0.0], [1.0]]), np.eye(2), np.array([[1.0, 0.0]]),
                  np.zeros((2, 2)), np.zeros((2, 1)), np.zeros((1, 2)))  # fmt: skip
    X = np.array([[2.0, 0.3], [0.3, 1.0]])
    ctrl, cond_N = lmi._scg_controller(P, X, np.linalg.inv(X), np.zeros((2, 2)),
                                       np.zeros((2, 1)), np.zeros((1, 2)))  # fmt: skip
    assert ctrl is None and cond_N > lmi.N_COND_MAX
    cert = Certificate("t", "optimal", "clarabel", 0.0, [check_definite("P", np.eye(2), "pos")])
    lmi._closed_loop_checks(cert, P, ctrl, cond_N, 1.0, "hinf")
    assert not cert.ok and [c.name for c in cert.failed] == ["N_condition"]


@pytest.mark.parametrize("seed", [0, 4, 7])
def test_h2_output_feedback_matches_h2syn(seed):
    Pss = regular_plant(seed)
    P = lmi.Plant.from_ss(Pss.A, Pss.B, Pss.C, Pss.D, 1, 1)
    K = control.h2syn(Pss, 1, 1)
    ref = control.system_norm(control.ss(*lmi.closed_loop(P, K.A, K.B, K.C, K.D)), 2)
    r = lmi.h2_output_feedback(P)
    assert r.certificate.ok
    assert sig(r.extra["lmi_optimum"]) == sig(ref)
    assert ref * (1 - 1e-6) <= r.value <= ref * (1 + 1.01 * lmi.OF_BACKOFF)
    cl = control.ss(*lmi.closed_loop(P, *r.controller))
    achieved = control.system_norm(cl, 2)
    assert ref * (1 - 1e-6) <= achieved <= r.value * (1 + 1e-7)
    assert r.extra["achieved"] == pytest.approx(achieved, rel=1e-6)


def test_norm_analysis_matches_python_control():
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    G = control.ss(A, B, C, 0)
    assert sig(lmi.h2_norm(A, B, C).value) == sig(control.system_norm(G, 2))
    assert sig(lmi.hinf_norm(A, B, C, [[0.0]]).value) == sig(control.system_norm(G, "inf"))


@pytest.mark.parametrize(("b", "w"), [(1e-4, 1.0), (1.0, 1e3), (1e-4, 1e3), (1e3, 1e-2)])
def test_norms_are_scale_invariant(b, w):
    """Input scale b and a w times faster system: the LMI norms match python-control to
    6 digits and the certificates hold (the LMIs are solved in scaled data)."""
    A = w * np.array([[0.0, 1.0], [-4.0, -0.4]])
    B = np.array([[0.0], [b * w]])
    C = np.array([[1.0, 0.0]])
    G = control.ss(A, B, C, 0)
    r2, ri = lmi.h2_norm(A, B, C), lmi.hinf_norm(A, B, C, [[0.0]])
    assert r2.certificate.ok and ri.certificate.ok
    assert sig(r2.value) == sig(control.system_norm(G, 2))
    assert sig(ri.value) == sig(control.system_norm(G, "inf"))
    # the numpy references inside the module agree with python-control too
    assert lmi.lyapunov_h2(A, B, C) == pytest.approx(control.system_norm(G, 2), rel=1e-9)
    assert lmi.hinf_hamiltonian(A, B, C, np.zeros((1, 1))) == pytest.approx(
        control.system_norm(G, "inf"), rel=1e-6
    )


@pytest.mark.parametrize("b", [1e-4, 1e3])
def test_state_feedback_synthesis_is_scale_invariant(b):
    """The control input in other units (B2 and D12 times b): H2 state feedback = LQR (scipy
    Riccati) and the scalar H-infinity optimum; the gains scale by 1/b, the norms do not."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    B2 = rng.normal(size=(3, 1))
    C1 = np.vstack([np.eye(3), np.zeros((1, 3))])
    D12 = np.vstack([np.zeros((3, 1)), [[1.0]]])
    r = lmi.h2_state_feedback(A, np.eye(3), b * B2, C1, b * D12)
    Pr = scipy.linalg.solve_continuous_are(A, B2, np.eye(3), np.eye(1))
    assert r.certificate.ok
    assert sig(r.value) == sig(np.sqrt(np.trace(Pr)))
    np.testing.assert_allclose(b * r.K, -B2.T @ Pr, rtol=1e-4)
    h = lmi.hinf_state_feedback([[-1.0]], [[1.0]], [[b]], [[1.0], [0.0]], [[0.0], [0.0]],
                                [[0.0], [b]])  # fmt: skip
    assert h.certificate.ok
    assert sig(h.value) == sig(1 / np.sqrt(2))
    assert b * h.K[0, 0] == pytest.approx(-1.0, abs=1e-3)


# ---------------------------------------------------------------------------------------
# certificates
# ---------------------------------------------------------------------------------------


def test_certificate_never_ok_when_inaccurate_or_failed():
    good = check_definite("P", np.eye(2), "pos")
    bad = check_definite("lyap", np.diag([-1.0, 1e-3]), "neg")
    assert good.ok and not bad.ok
    assert Certificate("t", "optimal", "clarabel", 0.0, [good]).ok
    assert not Certificate("t", "optimal_inaccurate", "clarabel", 0.0, [good]).ok
    assert not Certificate("t", "optimal", "clarabel", 0.0, [good, bad]).ok
    assert not Certificate("t", "optimal", "clarabel", 0.0, []).ok
    assert not LMICheck("nan", "neg", float("nan"), 1.0).ok
    # a solution with a violated LMI: min eig of a negative-definite claim is rebuilt in numpy
    S = np.array([[-1.0, 2.0], [2.0, -1.0]])  # eigenvalues -3, 1
    assert check_definite("S", S, "neg").extreme == pytest.approx(1.0)


def test_numpy_region_lmi_and_eigenvalue_check_equal_their_definitions():
    """The blockwise M_D(A, X) equals L (x) X + M (x) AX + M^T (x) AX^T (np.kron) bit for
    bit, and the batched eigenvalue check equals the worst f_D(z) taken one z at a time."""
    rng = np.random.default_rng(7)
    for r in (lmi.Region.halfplane(3.0), lmi.Region.disk(2.0, 0.5), lmi.Region.sector(60.0)):
        for n in (1, 2, 5):
            X, AX = rng.standard_normal((n, n)), rng.standard_normal((n, n))
            want = np.kron(r.L, X) + np.kron(r.M, AX) + np.kron(r.M.T, AX.T)
            assert r.lmi(AX, X).tobytes() == want.tobytes()
            for eigs in (np.linalg.eigvals(rng.standard_normal((n, n))), -rng.random(n)):
                worst, norm = -np.inf, 1.0
                for z in np.ravel(eigs):
                    ev = np.linalg.eigvalsh(r.characteristic(z))
                    if ev[-1] > worst:
                        worst, norm = float(ev[-1]), float(max(np.max(np.abs(ev)), 1e-300))
                c = lmi.eigenvalue_checks("e", eigs, r, 0.0)
                assert (c.extreme, c.norm) == (worst, norm)
                assert c.ok == r.contains(eigs)
    assert lmi.eigenvalue_checks("none", np.zeros(0), lmi.Region.disk(1.0), 0.0).extreme == -np.inf
