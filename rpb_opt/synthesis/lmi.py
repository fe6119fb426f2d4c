"""Generic LMI building blocks in cvxpy (solved by Clarabel, SCS as a fallback).

* LMI regions (Chilali & Gahinet, "H-infinity design with pole placement constraints: an LMI
  approach", IEEE TAC 41(3), 1996): a region ``D = {z : L + M z + M^T conj(z) < 0}`` holds all
  eigenvalues of ``A`` iff there is ``X > 0`` with
  ``M_D(A, X) = L (x) X + M (x) (A X) + M^T (x) (A X)^T < 0``. Half-planes (decay rate),
  disks and conic sectors (damping) are provided and can be intersected.
* Polytopic state feedback: with ``Y = K X`` the region LMIs for ``A_v + B_v K`` are linear in
  ``(X, Y)``; one common ``X`` over the vertices makes ``K`` valid for the whole convex hull
  (quadratic D-stability). The gain is minimised through the bound
  ``||K||_F^2 <= tr Z`` from ``[[Z, Y], [Y^T, X]] >= 0`` and ``X >= I`` (the region LMIs are
  homogeneous in ``(X, Y)``, so ``X >= I`` costs no feasibility).
* H2 and H-infinity analysis (Gramian bound, bounded-real lemma) and synthesis: state feedback
  and full-order output feedback with the linearising change of variables of Scherer,
  Gahinet & Chilali, "Multiobjective output-feedback control via LMI optimization",
  IEEE TAC 42(7), 1997.

All problems are scaled before the solve so that the solver sees O(1) data and the strictness
margin ``eps`` is relative: region and state-feedback problems by a time scale ``w`` and an input
scale ``beta``, norm analysis and H2/H-infinity synthesis by :class:`ScaledPlant` (balanced
states, time, input, output, control and measurement scales). Every result carries a
:class:`~rpb_opt.synthesis.certificate.Certificate` whose checks are recomputed in numpy from
the returned matrices; output-feedback certificates also check the closed loop with the
reconstructed controller (stability, achieved norm against the bound, conditioning of the
controller's state transformation).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from rpb_opt.synthesis.certificate import Certificate, LMICheck, check_definite, sym


class _Cvxpy:
    """cvxpy, imported at the first use of one of its names (with scipy.stats it takes
    about 0.5 s; a synthesis whose start gain needs no LMI never imports it)."""

    def __getattr__(self, name: str):
        import cvxpy

        return getattr(cvxpy, name)


cp = _Cvxpy()

SOLVERS = ("clarabel", "scs")

#: Strictness margin imposed on "< 0" LMIs in scaled units, per solver. The numpy check then
#: requires a relative margin of 1e-9, which a first-order solver may not reach.
DEFAULT_MARGIN = {"clarabel": 1e-7, "scs": 1e-5}


# ---------------------------------------------------------------------------------------
# Solving
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SolveInfo:
    """What the solver said: cvxpy status, solver name, times (s) and optimal value."""

    status: str
    solver: str
    solve_time_s: float
    wall_time_s: float
    value: float


def solve(problem: cp.Problem, solver: str = "clarabel", **opts) -> SolveInfo:
    """Solve with Clarabel or SCS; a solver exception becomes status ``solver_error``."""
    name = solver.lower()
    if name not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    kw: dict = (
        {"solver": cp.CLARABEL}
        if name == "clarabel"
        else {
            "solver": cp.SCS,
            "eps_abs": 1e-9,
            "eps_rel": 1e-9,
            "max_iters": 200_000,
        }
    )
    kw.update(opts)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():  # the status says it; the certificate decides
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(**kw)
        status = str(problem.status)
    except cp.error.SolverError:
        status = "solver_error"
    wall = time.perf_counter() - t0
    st = problem.solver_stats
    stime = float(st.solve_time) if st is not None and st.solve_time is not None else wall
    val = problem.value if problem.value is not None else float("nan")
    return SolveInfo(status, name, stime, wall, float(val))


def default_margin(solver: str) -> float:
    return DEFAULT_MARGIN.get(solver.lower(), 1e-6)


def _he(E):
    """E + E^T (cvxpy or numpy)."""
    return E + E.T


def _psd_sym(E):
    """Symmetrised cvxpy expression for a PSD constraint."""
    return (E + E.T) / 2


# ---------------------------------------------------------------------------------------
# LMI regions
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Region:
    """LMI region ``{z : L + M z + M^T conj(z) < 0}`` (Chilali & Gahinet 1996, Def. 2.1)."""

    name: str
    L: np.ndarray
    M: np.ndarray

    @classmethod
    def halfplane(cls, alpha: float) -> Region:
        """Re z < -alpha (decay rate alpha)."""
        return cls(f"decay({alpha:g})", np.array([[2.0 * alpha]]), np.array([[1.0]]))

    @classmethod
    def disk(cls, radius: float, center: float = 0.0) -> Region:
        """|z - center| < radius (center on the real axis)."""
        if radius <= 0:
            raise ValueError("disk radius must be > 0")
        L = np.array([[-radius, -center], [-center, -radius]], dtype=float)
        return cls(f"disk({center:g},{radius:g})", L, np.array([[0.0, 1.0], [0.0, 0.0]]))

    @classmethod
    def sector(cls, half_angle_deg: float) -> Region:
        """Conic sector about the negative real axis: |Im z| < -Re z tan(theta); all poles
        then have damping ratio above cos(theta)."""
        th = np.deg2rad(half_angle_deg)
        if not 0 < th < np.pi / 2:
            raise ValueError("sector half angle must lie in (0, 90) degrees")
        s, c = np.sin(th), np.cos(th)
        return cls(f"sector({half_angle_deg:g})", np.zeros((2, 2)), np.array([[s, c], [-c, s]]))

    def scaled(self, w: float) -> Region:
        """The same region for the time-scaled variable zeta = z / w."""
        return Region(self.name, self.L / w, self.M)

    def characteristic(self, z: complex) -> np.ndarray:
        """f_D(z) = L + M z + M^T conj(z) (Hermitian); negative definite iff z is in D."""
        return self.L + self.M * z + self.M.T * np.conj(z)

    def contains(self, eigs: np.ndarray, tol: float = 0.0) -> bool:
        return all(np.linalg.eigvalsh(self.characteristic(z))[-1] < -tol for z in np.ravel(eigs))

    def lmi(self, AX, X):
        """M_D(A, X) = L (x) X + M (x) AX + M^T (x) (AX)^T for numpy arrays or cvxpy expressions."""
        if isinstance(AX, np.ndarray) and isinstance(X, np.ndarray):
            # block (i, j) = L_ij X + M_ij AX + M_ji AX^T: the entries of the three Kronecker
            # products and their sum, in the same order (np.kron is slow on small blocks)
            L, M, AXT, k = self.L, self.M, AX.T, self.L.shape[0]
            return np.block(
                [[L[i, j] * X + M[i, j] * AX + M[j, i] * AXT for j in range(k)] for i in range(k)]
            )
        return cp.kron(self.L, X) + cp.kron(self.M, AX) + cp.kron(self.M.T, AX.T)


def eigenvalue_checks(name: str, eigs: np.ndarray, region: Region, tol: float) -> LMICheck:
    """Independent check that eigenvalues lie in a region: the worst f_D(z) over them."""
    worst, worst_norm = -np.inf, 1.0
    zs = np.ravel(eigs)
    # f_D(z) of every eigenvalue at once (the same entries), one batched eigvalsh
    F = region.L + region.M * zs[:, None, None] + region.M.T * np.conj(zs)[:, None, None]
    for ev in np.linalg.eigvalsh(F) if zs.size else ():
        if ev[-1] > worst:
            worst, worst_norm = float(ev[-1]), float(max(np.max(np.abs(ev)), 1e-300))
    return LMICheck(name, "neg", worst, worst_norm, tol)


# ---------------------------------------------------------------------------------------
# Scaling
# ---------------------------------------------------------------------------------------


def balance(A: np.ndarray) -> np.ndarray:
    """Diagonal similarity T (powers of 2) so that T^-1 A T is balanced (LAPACK gebal)."""
    _, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return np.diag(scale)


def time_scale(mats: Sequence[np.ndarray], regions: Sequence[Region] = ()) -> float:
    """A frequency w so that A / w and the scaled regions are O(1)."""
    w = max((float(np.max(np.abs(np.linalg.eigvals(A)))) for A in mats), default=1.0)
    for r in regions:
        w = max(w, float(np.max(np.abs(r.L))) / 2)
    return w if w > 0 else 1.0


# ---------------------------------------------------------------------------------------
# Analysis: common Lyapunov matrix for a region, decay rate
# ---------------------------------------------------------------------------------------


@dataclass
class LyapunovResult:
    X: np.ndarray | None
    certificate: Certificate


def common_lyapunov(
    A_list: Sequence[np.ndarray],
    regions: Sequence[Region],
    solver: str = "clarabel",
    cond_max: float = 1e6,
) -> LyapunovResult:
    """One X > 0 with M_D(A_v, X) < 0 for every vertex and region (quadratic D-stability of
    the convex hull of the A_v). Time-scaled; the most strictly feasible X is sought:
    max t s.t. I <= X <= cond_max I and M_D(A_v, X) <= -t I, so that a feasible answer is
    well inside the LMIs and the numpy check is meaningful (t <= 0: no certificate)."""
    A_list = [np.asarray(A, float) for A in A_list]
    n = A_list[0].shape[0]
    w = time_scale(A_list, regions)
    As = [A / w for A in A_list]
    rs = [r.scaled(w) for r in regions]
    X = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    cons = [X >> np.eye(n), X << cond_max * np.eye(n), t <= 1.0]
    for A in As:
        for r in rs:
            k = r.L.shape[0] * n
            cons.append(_psd_sym(r.lmi(A @ X, X)) << -t * np.eye(k))
    prob = cp.Problem(cp.Maximize(t), cons)
    info = solve(prob, solver)
    cert = Certificate("common_lyapunov", info.status, info.solver, info.solve_time_s)
    cert.notes.append(f"time scale w = {w:.6g}")
    if X.value is None:
        return LyapunovResult(None, cert)
    Xv = sym(X.value)
    cert.matrices["X"] = Xv
    cert.checks.append(check_definite("X", Xv, "pos"))
    for v, A in enumerate(As):
        for r in rs:
            cert.checks.append(check_definite(f"{r.name}[{v}]", r.lmi(A @ Xv, Xv), "neg"))
    return LyapunovResult(Xv, cert)


def bisect(
    feasible: Callable[[float], bool], lo: float, hi: float, rtol: float = 1e-3, max_iter: int = 60
) -> float:
    """Largest x in [lo, hi] with feasible(x), assuming feasible(lo) and monotonicity."""
    for _ in range(max_iter):
        if hi - lo <= rtol * max(abs(hi), abs(lo), 1e-12):
            break
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            lo = mid
        else:
            hi = mid
    return lo


def max_decay_rate(
    A_list: Sequence[np.ndarray], solver: str = "clarabel", rtol: float = 1e-4
) -> float:
    """Largest alpha with a common X: A_v X + X A_v^T + 2 alpha X < 0 (a generalised eigenvalue
    problem solved by bisection). For a single matrix it equals -max Re eig(A) (Lyapunov)."""
    A_list = [np.asarray(A, float) for A in A_list]
    w = time_scale(A_list)
    hi = max(float(np.max(np.abs(np.linalg.eigvals(A)))) for A in A_list) + w

    def feas(a: float) -> bool:
        res = common_lyapunov(A_list, [Region.halfplane(a)], solver)
        return res.certificate.ok

    lo = -hi
    if not feas(lo):
        return float("-inf")
    return bisect(feas, lo, hi, rtol)


# ---------------------------------------------------------------------------------------
# Polytopic state feedback with pole regions and a gain bound
# ---------------------------------------------------------------------------------------


@dataclass
class StateFeedbackResult:
    """K (unscaled), the common Lyapunov matrix X (scaled problem), the gain bound and the
    certificate. ``K`` is None when the solver returned nothing."""

    K: np.ndarray | None
    X: np.ndarray | None
    gain_bound: float
    certificate: Certificate
    alpha: float
    info: SolveInfo | None = None

    @property
    def ok(self) -> bool:
        return self.K is not None and self.certificate.ok


class PolytopicStateFeedback:
    """min ||W^1/2 K||_F (bound) s.t. eig(A_v + B_v K) in every region, at every vertex v.

    Variables X (n x n, common), Y = K X, Z: ``X >= I``, ``[[Z, Y], [Y^T, X]] >= 0``,
    ``M_D(A_v X + B_v Y, X) <= -eps I`` for each region and, with a decay parameter alpha,
    ``He(A_v X + B_v Y) + 2 alpha X <= -eps I``. The decay rate is a cvxpy Parameter so
    repeated solves (bisection, trade-off sweeps) reuse the compiled problem.

    Guarantee (Chilali & Gahinet 1996, Thm 2.2 with a common X): every matrix in the convex
    hull of the closed-loop vertex matrices has its eigenvalues in the intersection of the
    regions and decay faster than alpha; ``||K||_F <= gain_bound``.
    """

    def __init__(
        self,
        A_list: Sequence[np.ndarray],
        B_list: Sequence[np.ndarray],
        regions: Sequence[Region] = (),
        weight: np.ndarray | None = None,
        solver: str = "clarabel",
        margin: float | None = None,
        with_decay: bool = True,
        scale: float | None = None,
    ) -> None:
        self.A_list = [np.asarray(A, float) for A in A_list]
        self.B_list = [np.asarray(B, float) for B in B_list]
        if len(self.A_list) != len(self.B_list) or not self.A_list:
            raise ValueError("need as many A as B vertex matrices (at least one)")
        n, m = self.B_list[0].shape
        self.n, self.m = n, m
        self.regions = list(regions)
        self.solver = solver
        self.eps = default_margin(solver) if margin is None else margin
        self.with_decay = with_decay
        # scaling: time by w, input by beta (B / (w beta) has unit norm)
        self.w = scale or time_scale(self.A_list, self.regions)
        self.beta = max(float(np.linalg.norm(B, 2)) for B in self.B_list) / self.w or 1.0
        self.As = [A / self.w for A in self.A_list]
        self.Bs = [B / (self.w * self.beta) for B in self.B_list]
        self.rs = [r.scaled(self.w) for r in self.regions]
        W = np.eye(m) if weight is None else np.asarray(weight, float)
        self.W = W
        self._X = cp.Variable((n, n), symmetric=True)
        self._Y = cp.Variable((m, n))
        self._Z = cp.Variable((m, m), symmetric=True)
        self._alpha = cp.Parameter(nonneg=True, value=0.0)
        X, Y, Z = self._X, self._Y, self._Z
        cons = [X >> np.eye(n), _psd_sym(cp.bmat([[Z, Y], [Y.T, X]])) >> 0]
        for A, B in zip(self.As, self.Bs, strict=True):
            AXBY = A @ X + B @ Y
            if with_decay:
                cons.append(_psd_sym(_he(AXBY) + 2 * self._alpha * X) << -self.eps * np.eye(n))
            for r in self.rs:
                cons.append(_psd_sym(r.lmi(AXBY, X)) << -self.eps * np.eye(r.L.shape[0] * n))
        self.problem = cp.Problem(cp.Minimize(cp.trace(W @ Z)), cons)

    def solve(self, alpha: float = 0.0) -> StateFeedbackResult:
        """Solve for decay rate ``alpha`` (1/s, unscaled) and check the result in numpy."""
        self._alpha.value = max(float(alpha), 0.0) / self.w
        info = solve(self.problem, self.solver)
        cert = Certificate("polytopic_state_feedback", info.status, info.solver, info.solve_time_s)
        cert.notes.append(f"time scale w = {self.w:.6g} 1/s, input scale beta = {self.beta:.6g}")
        if self._X.value is None or self._Y.value is None:
            return StateFeedbackResult(None, None, float("nan"), cert, alpha, info)
        X = sym(self._X.value)
        Kbar = np.linalg.solve(X.T, self._Y.value.T).T  # Y X^-1
        K = Kbar / self.beta
        Z = sym(self._Z.value)
        cert.matrices.update({"X": X, "K_scaled": Kbar})
        cert.checks.append(check_definite("X", X, "pos"))
        a = self._alpha.value
        for v, (A, B) in enumerate(zip(self.As, self.Bs, strict=True)):
            Acl = A + B @ Kbar
            AX = Acl @ X
            eig = np.linalg.eigvals(Acl)  # once for every region's check
            if self.with_decay:
                cert.checks.append(check_definite(f"decay[{v}]", _he(AX) + 2 * a * X, "neg"))
                cert.checks.append(
                    eigenvalue_checks(f"eig_decay[{v}]", eig, Region.halfplane(a), 0)
                )
            for r in self.rs:
                cert.checks.append(check_definite(f"{r.name}[{v}]", r.lmi(AX, X), "neg"))
                cert.checks.append(eigenvalue_checks(f"eig_{r.name}[{v}]", eig, r, 0))
        # gain bound: ||W^1/2 Kbar X^1/2||_F^2 <= tr(W Z); X >= I then bounds ||W^1/2 Kbar||_F
        trWZ = float(np.trace(self.W @ Z))
        actual = float(np.trace(self.W @ Kbar @ X @ Kbar.T))
        # (scaled data: an absolute slack of 1e-8 covers the solver tolerance at K = 0)
        bound_gap = trWZ - actual + 1e-8 * (1.0 + trWZ)
        cert.checks.append(LMICheck("gain_bound", "pos", bound_gap, 1.0 + trWZ, 0.0))
        gain_bound = float(np.sqrt(max(trWZ, 0.0))) / self.beta
        return StateFeedbackResult(K, X, gain_bound, cert, alpha, info)

    def feasible(self, alpha: float) -> bool:
        return self.solve(alpha).ok


# ---------------------------------------------------------------------------------------
# Scaling of a generalised plant
# ---------------------------------------------------------------------------------------


def _nrm(M: np.ndarray) -> float:
    """Spectral norm, 1 for an empty or zero matrix (a scale factor that leaves it alone)."""
    v = float(np.linalg.norm(M, 2)) if M.size else 0.0
    return v if v > 0 and np.isfinite(v) else 1.0


@dataclass(frozen=True)
class ScaledPlant:
    """A generalised plant in O(1) units.

    States are balanced (``x = T xs``), time is scaled by ``w`` (``s = w sigma``), the
    exogenous input and performance output by ``beta`` and ``gamma`` and the control input and
    measurement by ``su`` and ``sy``, so that ``B1, C1, B2, C2`` of the scaled plant have unit
    norm and its closed-loop transfer function is ``T_zw(w sigma) / (beta gamma)``. Hence
    ``||T_zw||_2 = sqrt(w) beta gamma ||T_s||_2`` and ``||T_zw||_inf = beta gamma ||T_s||_inf``;
    a scaled state feedback ``Ks`` is ``K = su sqrt(w) Ks T^-1`` and a scaled controller
    ``(Ak, Bk, Ck, Dk)`` is ``(w Ak, sqrt(w) Bk / sy, su sqrt(w) Ck, su Dk / sy)``.
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray
    T: np.ndarray
    w: float
    beta: float
    gamma: float
    su: float
    sy: float

    @classmethod
    def build(cls, A, B1, C1, D11, B2=None, C2=None, D12=None, D21=None) -> ScaledPlant:
        A, B1, C1, D11 = (np.atleast_2d(np.asarray(M, float)) for M in (A, B1, C1, D11))
        n, m1, p1 = A.shape[0], B1.shape[1], C1.shape[0]
        B2 = np.zeros((n, 0)) if B2 is None else np.atleast_2d(np.asarray(B2, float))
        C2 = np.zeros((0, n)) if C2 is None else np.atleast_2d(np.asarray(C2, float))
        D12 = np.zeros((p1, B2.shape[1])) if D12 is None else np.atleast_2d(np.asarray(D12, float))
        D21 = np.zeros((C2.shape[0], m1)) if D21 is None else np.atleast_2d(np.asarray(D21, float))
        T = balance(A)
        Ti = np.diag(1.0 / np.diag(T))
        Ab = Ti @ A @ T
        w = float(np.max(np.abs(np.linalg.eigvals(Ab)))) if n else 1.0
        if not w > 0:
            w = _nrm(Ab)
        rw = np.sqrt(w)
        fB1, fC1, fB2, fC2 = _nrm(Ti @ B1), _nrm(C1 @ T), _nrm(Ti @ B2), _nrm(C2 @ T)
        beta, gamma = fB1 / rw, fC1 / rw
        # u and y: geometric mean of the scales that normalise (B2, D12) and (C2, D21)
        su = rw / fB2
        if np.any(D12):
            su = float(np.sqrt(su * gamma / _nrm(D12)))
        sy = fC2 / rw
        if np.any(D21):
            sy = float(np.sqrt(sy * _nrm(D21) / beta))
        return cls(
            Ab / w,
            Ti @ B1 / fB1,
            Ti @ B2 * (su / rw),
            C1 @ T / fC1,
            C2 @ T / (rw * sy),
            D11 / (beta * gamma),
            D12 * su / gamma,
            D21 / (sy * beta),
            T,
            w,
            beta,
            gamma,
            su,
            sy,
        )

    @property
    def h2_factor(self) -> float:
        return float(np.sqrt(self.w) * self.beta * self.gamma)

    @property
    def hinf_factor(self) -> float:
        return float(self.beta * self.gamma)

    def gain(self, Ks: np.ndarray) -> np.ndarray:
        return self.su * np.sqrt(self.w) * Ks @ np.diag(1.0 / np.diag(self.T))

    def controller(self, Ak, Bk, Ck, Dk):
        rw = np.sqrt(self.w)
        return self.w * Ak, rw * Bk / self.sy, self.su * rw * Ck, self.su * Dk / self.sy

    def note(self) -> str:
        return (
            f"scaled data: time scale w = {self.w:.6g} 1/s, input scale {self.beta:.6g}, "
            f"output scale {self.gamma:.6g}, control scale {self.su:.6g}, "
            f"measurement scale {self.sy:.6g}, balanced states"
        )


# ---------------------------------------------------------------------------------------
# Closed-loop norms in numpy (independent of the LMIs)
# ---------------------------------------------------------------------------------------


def lyapunov_h2(A, B, C) -> float:
    """H2 norm of a stable strictly proper system from the controllability Gramian
    (Lyapunov equation); inf for an unstable A."""
    if np.linalg.eigvals(A).real.max() >= 0:
        return float("inf")
    Wc = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    return float(np.sqrt(max(np.trace(C @ Wc @ C.T), 0.0)))


def hinf_hamiltonian(A, B, C, D, rtol: float = 1e-10) -> float:
    """H-infinity norm of a stable system (inf for an unstable A) by the two-step algorithm
    of Bruinsma & Steinbuch (Systems & Control Letters 14, 1990): the imaginary-axis
    eigenvalues of the bounded-real Hamiltonian at (1 + 2 rtol) times a lower bound give
    frequencies whose midpoints raise the lower bound; every value is a singular value of
    G(j omega) evaluated directly, so the result is a lower bound within rtol of the norm."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    poles = np.linalg.eigvals(A)
    if poles.size and poles.real.max() >= 0:
        return float("inf")
    n, m, p = A.shape[0], B.shape[1], C.shape[0]

    def sv(om: float) -> float:
        G = C @ np.linalg.solve(1j * om * np.eye(n) - A, B) + D
        return float(np.linalg.norm(G, 2))

    cand = [0.0] + [float(abs(z)) for z in poles]
    lo = max([sv(om) for om in cand] + [float(np.linalg.norm(D, 2)) if D.size else 0.0])
    if lo == 0.0:
        return 0.0
    for _ in range(100):
        g = (1.0 + 2.0 * rtol) * lo
        R = D.T @ D - g * g * np.eye(m)
        S = D @ D.T - g * g * np.eye(p)
        Ri = np.linalg.inv(R)
        H = np.block(
            [
                [A - B @ Ri @ D.T @ C, -g * B @ Ri @ B.T],
                [g * C.T @ np.linalg.inv(S) @ C, -A.T + C.T @ D @ Ri @ B.T],
            ]
        )
        ev = np.linalg.eigvals(H)
        on_axis = (np.abs(ev.real) <= 1e-7 * np.maximum(1.0, np.abs(ev))) & (ev.imag >= 0)
        om = np.sort(ev.imag[on_axis])
        if om.size < 2:
            return lo
        mids = 0.5 * (om[:-1] + om[1:])
        new = max(sv(float(x)) for x in mids)
        if new <= lo * (1.0 + rtol):
            return max(lo, new)
        lo = new
    return lo


# ---------------------------------------------------------------------------------------
# H2 / H-infinity analysis
# ---------------------------------------------------------------------------------------


@dataclass
class NormResult:
    """A norm (bound) with its certificate and, for synthesis, the controller."""

    value: float
    certificate: Certificate
    K: np.ndarray | None = None
    controller: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    extra: dict = field(default_factory=dict)


def h2_norm(A, B, C, solver: str = "clarabel", margin: float | None = None) -> NormResult:
    """H2 norm of a stable, strictly proper system: min tr(C X C^T) s.t.
    A X + X A^T + B B^T <= -eps I (X bounds the controllability Gramian), in scaled data."""
    A, B, C = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C))
    S = ScaledPlant.build(A, B, C, np.zeros((C.shape[0], B.shape[1])))
    A, B, C = S.A, S.B1, S.C1
    n = A.shape[0]
    eps = default_margin(solver) if margin is None else margin
    X = cp.Variable((n, n), symmetric=True)
    cons = [_psd_sym(A @ X + X @ A.T + B @ B.T) << -eps * np.eye(n), X >> 0]
    prob = cp.Problem(cp.Minimize(cp.trace(C @ X @ C.T)), cons)
    info = solve(prob, solver)
    cert = Certificate("h2_norm", info.status, info.solver, info.solve_time_s)
    cert.notes.append(S.note())
    if X.value is None:
        return NormResult(float("nan"), cert)
    Xv = sym(X.value)
    cert.matrices["X"] = Xv
    cert.checks.append(check_definite("gramian_bound", A @ Xv + Xv @ A.T + B @ B.T, "neg"))
    cert.checks.append(check_definite("X", Xv, "pos"))
    value = S.h2_factor * float(np.sqrt(max(np.trace(C @ Xv @ C.T), 0.0)))
    return NormResult(value, cert)


def hinf_norm(A, B, C, D, solver: str = "clarabel", margin: float | None = None) -> NormResult:
    """H-infinity norm by the bounded-real lemma: min gamma s.t. P > 0 and
    [[A^T P + P A, P B, C^T], [B^T P, -gamma I, D^T], [C, D, -gamma I]] <= -eps I,
    in scaled data."""
    S = ScaledPlant.build(A, B, C, D)
    A, B, C, D = S.A, S.B1, S.C1, S.D11
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    eps = default_margin(solver) if margin is None else margin
    P = cp.Variable((n, n), symmetric=True)
    g = cp.Variable()
    blk = cp.bmat(
        [[A.T @ P + P @ A, P @ B, C.T], [B.T @ P, -g * np.eye(m), D.T], [C, D, -g * np.eye(p)]]
    )
    cons = [P >> eps * np.eye(n), _psd_sym(blk) << -eps * np.eye(n + m + p)]
    prob = cp.Problem(cp.Minimize(g), cons)
    info = solve(prob, solver)
    cert = Certificate("hinf_norm", info.status, info.solver, info.solve_time_s)
    cert.notes.append(S.note())
    if P.value is None:
        return NormResult(float("nan"), cert)
    Pv, gv = sym(P.value), float(g.value)
    blk_v = np.block(
        [
            [A.T @ Pv + Pv @ A, Pv @ B, C.T],
            [B.T @ Pv, -gv * np.eye(m), D.T],
            [C, D, -gv * np.eye(p)],
        ]
    )
    cert.matrices["P"] = Pv
    cert.checks += [check_definite("P", Pv, "pos"), check_definite("bounded_real", blk_v, "neg")]
    return NormResult(S.hinf_factor * gv, cert)


# ---------------------------------------------------------------------------------------
# State-feedback synthesis
# ---------------------------------------------------------------------------------------


def h2_state_feedback(
    A, B1, B2, C1, D12, solver: str = "clarabel", margin: float | None = None
) -> NormResult:
    """Optimal H2 state feedback u = K x: min tr W s.t.
    [[W, C1 X + D12 Y], [*, X]] >= 0 and He(A X + B2 Y) + B1 B1^T <= -eps I, K = Y X^-1
    (scaled data). Equals LQR with Q = C1^T C1, R = D12^T D12 when C1^T D12 = 0."""
    C1 = np.atleast_2d(np.asarray(C1, float))
    S = ScaledPlant.build(A, B1, C1, np.zeros((C1.shape[0], np.atleast_2d(B1).shape[1])),
                          B2=B2, D12=D12)  # fmt: skip
    A, B1, B2, C1, D12 = S.A, S.B1, S.B2, S.C1, S.D12
    n, m2, p1 = A.shape[0], B2.shape[1], C1.shape[0]
    eps = default_margin(solver) if margin is None else margin
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m2, n))
    W = cp.Variable((p1, p1), symmetric=True)
    CXDY = C1 @ X + D12 @ Y
    cons = [
        _psd_sym(cp.bmat([[W, CXDY], [CXDY.T, X]])) >> 0,
        _psd_sym(_he(A @ X + B2 @ Y) + B1 @ B1.T) << -eps * np.eye(n),
    ]
    prob = cp.Problem(cp.Minimize(cp.trace(W)), cons)
    info = solve(prob, solver)
    cert = Certificate("h2_state_feedback", info.status, info.solver, info.solve_time_s)
    cert.notes.append(S.note())
    if X.value is None or Y.value is None:
        return NormResult(float("nan"), cert)
    Xv = sym(X.value)
    Ks = np.linalg.solve(Xv, Y.value.T).T
    Acl = A + B2 @ Ks
    cert.matrices.update({"X": Xv})
    cert.checks += [
        check_definite("X", Xv, "pos"),
        check_definite("gramian_bound", Acl @ Xv + Xv @ Acl.T + B1 @ B1.T, "neg"),
    ]
    Ccl = C1 + D12 @ Ks
    value = S.h2_factor * float(np.sqrt(max(np.trace(Ccl @ Xv @ Ccl.T), 0.0)))
    return NormResult(value, cert, K=S.gain(Ks))


def hinf_state_feedback(
    A, B1, B2, C1, D11, D12, solver: str = "clarabel", margin: float | None = None
) -> NormResult:
    """H-infinity state feedback: min gamma s.t. X > 0 and
    [[He(A X + B2 Y), B1, (C1 X + D12 Y)^T], [B1^T, -gamma I, D11^T],
     [C1 X + D12 Y, D11, -gamma I]] <= -eps I,  K = Y X^-1 (scaled data)."""
    S = ScaledPlant.build(A, B1, C1, D11, B2=B2, D12=D12)
    A, B1, B2, C1, D11, D12 = S.A, S.B1, S.B2, S.C1, S.D11, S.D12
    n, m1, m2, p1 = A.shape[0], B1.shape[1], B2.shape[1], C1.shape[0]
    eps = default_margin(solver) if margin is None else margin
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m2, n))
    g = cp.Variable()
    CXDY = C1 @ X + D12 @ Y
    blk = cp.bmat(
        [
            [_he(A @ X + B2 @ Y), B1, CXDY.T],
            [B1.T, -g * np.eye(m1), D11.T],
            [CXDY, D11, -g * np.eye(p1)],
        ]
    )
    cons = [X >> eps * np.eye(n), _psd_sym(blk) << -eps * np.eye(n + m1 + p1)]
    prob = cp.Problem(cp.Minimize(g), cons)
    info = solve(prob, solver)
    cert = Certificate("hinf_state_feedback", info.status, info.solver, info.solve_time_s)
    cert.notes.append(S.note())
    if X.value is None or Y.value is None:
        return NormResult(float("nan"), cert)
    Xv, gv = sym(X.value), float(g.value)
    Ks = np.linalg.solve(Xv, Y.value.T).T
    CX = (C1 + D12 @ Ks) @ Xv
    blk_v = np.block(
        [
            [_he((A + B2 @ Ks) @ Xv), B1, CX.T],
            [B1.T, -gv * np.eye(m1), D11.T],
            [CX, D11, -gv * np.eye(p1)],
        ]
    )
    cert.matrices["X"] = Xv
    cert.checks += [check_definite("X", Xv, "pos"), check_definite("bounded_real", blk_v, "neg")]
    return NormResult(S.hinf_factor * gv, cert, K=S.gain(Ks))


# ---------------------------------------------------------------------------------------
# Full-order output feedback (Scherer, Gahinet & Chilali 1997)
# ---------------------------------------------------------------------------------------

#: Relative back-off of the optimal bound before the controller is reconstructed: the
#: second solve keeps the bound within (1 + OF_BACKOFF) of the optimum and moves X, Y away
#: from the coupling boundary ``[[X, I], [I, Y]] > 0`` where ``N = I - Y X`` is singular.
OF_BACKOFF = 1e-4

#: Largest accepted condition number of N = I - Y X (the controller's state transformation).
N_COND_MAX = 1e6


@dataclass(frozen=True)
class Plant:
    """Generalised plant x' = A x + B1 w + B2 u, z = C1 x + D11 w + D12 u,
    y = C2 x + D21 w (+ D22 u, which must be 0 here)."""

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray

    @classmethod
    def from_ss(cls, A, B, C, D, nmeas: int, ncon: int) -> Plant:
        """Partition a plant with inputs (w, u) and outputs (z, y) as python-control does."""
        A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
        m1 = B.shape[1] - ncon
        p1 = C.shape[0] - nmeas
        if np.any(D[p1:, m1:] != 0):
            raise ValueError("D22 must be zero")
        return cls(A, B[:, :m1], B[:, m1:], C[:p1], C[p1:], D[:p1, :m1], D[:p1, m1:], D[p1:, :m1])


def _scaled(P: Plant) -> tuple[Plant, ScaledPlant]:
    S = ScaledPlant.build(P.A, P.B1, P.C1, P.D11, P.B2, P.C2, P.D12, P.D21)
    return Plant(S.A, S.B1, S.B2, S.C1, S.C2, S.D11, S.D12, S.D21), S


def _scg_variables(P: Plant):
    n, m2, p2 = P.A.shape[0], P.B2.shape[1], P.C2.shape[0]
    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((n, n), symmetric=True)
    Ah = cp.Variable((n, n))
    Bh = cp.Variable((n, p2))
    Ch = cp.Variable((m2, n))
    return X, Y, Ah, Bh, Ch


def _scg_blocks(P: Plant, X, Y, Ah, Bh, Ch, lib=cp):
    """A(v), B(v), C(v) of SGC97 (eq. 30) with D_hat = 0."""
    bm = lib.bmat if lib is cp else np.block
    Av = bm([[P.A @ X + P.B2 @ Ch, P.A], [Ah, Y @ P.A + Bh @ P.C2]])
    Bv = bm([[P.B1], [Y @ P.B1 + Bh @ P.D21]])
    Cv = bm([[P.C1 @ X + P.D12 @ Ch, P.C1]])
    return Av, Bv, Cv


def _scg_controller(P: Plant, X, Y, Ah, Bh, Ch):
    """Controller from the SGC97 variables with M = I, N = I - Y X (so M N^T = I - X Y).
    None when N is singular or worse conditioned than :data:`N_COND_MAX`."""
    n = P.A.shape[0]
    N = np.eye(n) - Y @ X
    c = float(np.linalg.cond(N)) if np.all(np.isfinite(N)) else float("inf")
    if not c <= N_COND_MAX:
        return None, c
    try:
        Ck = Ch
        Bk = np.linalg.solve(N, Bh)
        Ak = np.linalg.solve(N, Ah - N @ Bk @ P.C2 @ X - Y @ P.B2 @ Ck - Y @ P.A @ X)
    except np.linalg.LinAlgError:
        return None, float("inf")
    Dk = np.zeros((P.B2.shape[1], P.C2.shape[0]))
    return (Ak, Bk, Ck, Dk), c


def closed_loop(P: Plant, Ak, Bk, Ck, Dk):
    """Closed loop of the plant with u = Ck xk + Dk y, xk' = Ak xk + Bk y."""
    A = np.block([[P.A + P.B2 @ Dk @ P.C2, P.B2 @ Ck], [Bk @ P.C2, Ak]])
    B = np.vstack([P.B1 + P.B2 @ Dk @ P.D21, Bk @ P.D21])
    C = np.hstack([P.C1 + P.D12 @ Dk @ P.C2, P.D12 @ Ck])
    D = P.D11 + P.D12 @ Dk @ P.D21
    return A, B, C, D


def _maximise_coupling(prob_cons, X, Y, n: int, solver: str, cap: float):
    """Second solve at the backed-off bound: max t s.t. [[X, I], [I, Y]] >= t I and
    X, Y <= cap I (keeps N = I - Y X well conditioned)."""
    t = cp.Variable()
    XY = cp.bmat([[X, np.eye(n)], [np.eye(n), Y]])
    cons = [
        *prob_cons,
        _psd_sym(XY) >> t * np.eye(2 * n),
        X << cap * np.eye(n),
        Y << cap * np.eye(n),
    ]
    return solve(cp.Problem(cp.Maximize(t), cons), solver)


def _closed_loop_checks(cert: Certificate, Ps: Plant, ctrl, cond_N: float, bound: float,
                        kind: str) -> float:  # fmt: skip
    """Closed loop of the scaled plant with the reconstructed controller: condition of N,
    eigenvalues, achieved norm (Lyapunov equation or Hamiltonian) against the bound."""
    cert.notes.append(f"cond(I - Y X) = {cond_N:.3g} (limit {N_COND_MAX:.0e})")
    cert.checks.append(
        LMICheck(
            "N_condition",
            "pos",
            N_COND_MAX - cond_N if np.isfinite(cond_N) else -1.0,
            N_COND_MAX,
            0.0,
        )  # fmt: skip
    )
    if ctrl is None:
        return float("nan")
    A, B, C, D = closed_loop(Ps, *ctrl)
    ev = np.linalg.eigvals(A) if np.all(np.isfinite(A)) else np.array([np.nan])
    cert.checks.append(
        LMICheck(
            "closed_loop_stable", "neg", float(np.max(ev.real)), float(np.max(np.abs(ev))), 1e-9
        )  # fmt: skip
    )
    if not np.all(np.isfinite(ev)) or np.max(ev.real) >= 0:
        return float("inf")
    if kind == "h2":
        achieved = lyapunov_h2(A, B, C)
    else:
        achieved = hinf_hamiltonian(A, B, C, D)
    # the strict LMI gives achieved < bound; 1e-7 covers the rounding of the reconstruction
    cert.checks.append(
        LMICheck("achieved_norm", "pos", bound * (1.0 + 1e-7) - achieved, bound, 0.0)
    )
    cert.notes.append(f"closed loop: achieved norm {achieved:.8g} (scaled), bound {bound:.8g}")
    return achieved


def hinf_output_feedback(
    P: Plant, solver: str = "clarabel", margin: float | None = None
) -> NormResult:
    """Optimal full-order H-infinity output feedback (SGC97, Thm for the H-infinity channel):
    min gamma s.t. [[X, I], [I, Y]] > 0 and
    [[He A(v), B(v), C(v)^T], [*, -gamma I, D11^T], [*, *, -gamma I]] < 0, in scaled data.
    The bound is then backed off by :data:`OF_BACKOFF` and X, Y moved away from the coupling
    boundary before the controller is reconstructed; the certificate checks the transformed
    LMIs and the closed loop with that controller (stability, achieved norm <= bound)."""
    P, S = _scaled(P)
    n, m1, p1 = P.A.shape[0], P.B1.shape[1], P.C1.shape[0]
    eps = default_margin(solver) if margin is None else margin
    X, Y, Ah, Bh, Ch = _scg_variables(P)
    g = cp.Variable()
    Av, Bv, Cv = _scg_blocks(P, X, Y, Ah, Bh, Ch)
    blk = cp.bmat(
        [
            [_he(Av), Bv, Cv.T],
            [Bv.T, -g * np.eye(m1), P.D11.T],
            [Cv, P.D11, -g * np.eye(p1)],
        ]
    )
    XY = cp.bmat([[X, np.eye(n)], [np.eye(n), Y]])
    cons = [_psd_sym(XY) >> eps * np.eye(2 * n), _psd_sym(blk) << -eps * np.eye(2 * n + m1 + p1)]
    prob = cp.Problem(cp.Minimize(g), cons)
    info = solve(prob, solver)
    cert = Certificate("hinf_output_feedback", info.status, info.solver, info.solve_time_s)
    cert.notes.append(S.note())
    if X.value is None or info.status != "optimal":
        return NormResult(float("nan"), cert)
    g_opt = float(g.value)
    g_b = g_opt * (1.0 + OF_BACKOFF)
    cap = 10.0 * max(np.linalg.norm(X.value, 2), np.linalg.norm(Y.value, 2), 1.0)
    info2 = _maximise_coupling([*cons, g <= g_b], X, Y, n, solver, cap)
    cert.status = info2.status
    cert.solve_time_s += info2.solve_time_s
    cert.notes.append(f"LMI optimum {S.hinf_factor * g_opt:.10g}, backed off by {OF_BACKOFF:g}")
    if X.value is None:
        return NormResult(float("nan"), cert)
    vals = [sym(X.value), sym(Y.value), Ah.value, Bh.value, Ch.value]
    gv = float(g.value)
    Av_, Bv_, Cv_ = _scg_blocks(P, *vals, lib=np)
    blk_v = np.block(
        [[_he(Av_), Bv_, Cv_.T], [Bv_.T, -gv * np.eye(m1), P.D11.T], [Cv_, P.D11, -gv * np.eye(p1)]]
    )
    XYv = np.block([[vals[0], np.eye(n)], [np.eye(n), vals[1]]])
    cert.checks += [check_definite("XY", XYv, "pos"), check_definite("bounded_real", blk_v, "neg")]
    cert.matrices.update({"X": vals[0], "Y": vals[1]})
    ctrl_s, cond_N = _scg_controller(P, *vals)
    achieved = _closed_loop_checks(cert, P, ctrl_s, cond_N, gv, "hinf")
    ctrl = None if ctrl_s is None else S.controller(*ctrl_s)
    extra = {
        "lmi_optimum": S.hinf_factor * g_opt,
        "achieved": S.hinf_factor * achieved,
        "cond_N": cond_N,
    }
    return NormResult(S.hinf_factor * gv, cert, controller=ctrl, extra=extra)


def h2_output_feedback(
    P: Plant, solver: str = "clarabel", margin: float | None = None
) -> NormResult:
    """Optimal full-order H2 output feedback (SGC97, H2 channel; needs D11 = 0):
    min tr W s.t. [[He A(v), B(v)], [B(v)^T, -I]] < 0 and [[X(v), C(v)^T], [C(v), W]] > 0,
    in scaled data, with the same back-off and closed-loop checks as
    :func:`hinf_output_feedback`."""
    if np.any(P.D11 != 0):
        raise ValueError("H2 output feedback needs D11 = 0")
    P, S = _scaled(P)
    n, m1, p1 = P.A.shape[0], P.B1.shape[1], P.C1.shape[0]
    eps = default_margin(solver) if margin is None else margin
    X, Y, Ah, Bh, Ch = _scg_variables(P)
    W = cp.Variable((p1, p1), symmetric=True)
    Av, Bv, Cv = _scg_blocks(P, X, Y, Ah, Bh, Ch)
    lyap = cp.bmat([[_he(Av), Bv], [Bv.T, -np.eye(m1)]])
    XY = cp.bmat([[X, np.eye(n)], [np.eye(n), Y]])
    gram = cp.bmat([[XY, Cv.T], [Cv, W]])
    cons = [_psd_sym(lyap) << -eps * np.eye(2 * n + m1), _psd_sym(gram) >> eps * np.eye(2 * n + p1)]
    prob = cp.Problem(cp.Minimize(cp.trace(W)), cons)
    info = solve(prob, solver)
    cert = Certificate("h2_output_feedback", info.status, info.solver, info.solve_time_s)
    cert.notes.append(S.note())
    if X.value is None or info.status != "optimal":
        return NormResult(float("nan"), cert)
    t_opt = float(np.trace(W.value))
    cap = 10.0 * max(np.linalg.norm(X.value, 2), np.linalg.norm(Y.value, 2), 1.0)
    t_b = t_opt * (1.0 + OF_BACKOFF) ** 2
    info2 = _maximise_coupling([*cons, cp.trace(W) <= t_b], X, Y, n, solver, cap)
    cert.status = info2.status
    cert.solve_time_s += info2.solve_time_s
    cert.notes.append(
        f"LMI optimum {S.h2_factor * np.sqrt(max(t_opt, 0.0)):.10g}, backed off by {OF_BACKOFF:g}"
    )
    if X.value is None:
        return NormResult(float("nan"), cert)
    vals = [sym(X.value), sym(Y.value), Ah.value, Bh.value, Ch.value]
    Wv = sym(W.value)
    Av_, Bv_, Cv_ = _scg_blocks(P, *vals, lib=np)
    XYv = np.block([[vals[0], np.eye(n)], [np.eye(n), vals[1]]])
    cert.checks += [
        check_definite("lyapunov", np.block([[_he(Av_), Bv_], [Bv_.T, -np.eye(m1)]]), "neg"),
        check_definite("gramian", np.block([[XYv, Cv_.T], [Cv_, Wv]]), "pos"),
    ]
    cert.matrices.update({"X": vals[0], "Y": vals[1], "W": Wv})
    bound = float(np.sqrt(max(np.trace(Wv), 0.0)))
    ctrl_s, cond_N = _scg_controller(P, *vals)
    achieved = _closed_loop_checks(cert, P, ctrl_s, cond_N, bound, "h2")
    ctrl = None if ctrl_s is None else S.controller(*ctrl_s)
    extra = {
        "lmi_optimum": S.h2_factor * float(np.sqrt(max(t_opt, 0.0))),
        "achieved": S.h2_factor * achieved,
        "cond_N": cond_N,
    }
    return NormResult(S.h2_factor * bound, cert, controller=ctrl, extra=extra)
