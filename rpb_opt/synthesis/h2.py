"""Certified H2 synthesis of a static error feedback k_e on the full sampled DSS loop over the
vertices of the uncertainty box: the sensor noise is in the objective.

Cost of a gain K at a plant theta (the sampled loop with hold and computation delay, white
inputs per controller sample, exact discrete Lyapunov equations)::

    J(K, theta) = w_u sum_i var(u_i | sensor noise) + w_e sum_i var(e_i | excitation, noise)

with every displacement and force noise channel at its own standard deviation and the
excitation r' through its band-pass filter. ``u`` is the actuator demand, ``e = z_N - z_P``
the synchronisation error. The synthesis minimises ``max_v J(K, theta_v)`` over the vertices
subject to robust stability (and the decay ``full_loop_decay``) at every vertex and at
seeded interior plants.

The loop is affine in K (``A(K) = A0 + L_b K R_c``, ``B(K) = B0 + L_b K R_e``, and the same
for C, D with ``L_d``: :class:`FactoredLoop`), so for a fixed plant the problem is bilinear
in K and a Lyapunov matrix. It is solved by iterated *extended* LMIs: for a discrete system
``(A, B, C, D)``, ``||T||_2^2 < tr W`` iff there are ``P = P^T`` and a slack ``G`` with::

    [[P, A G, B], [G^T A^T, G + G^T - P, 0], [B^T, 0, I]] > 0
    [[W, C G, D], [G^T C^T, G + G^T - P, 0], [D^T, 0, I]] > 0

(de Oliveira, Geromel & Bernussou, "Extended H2 and H-infinity norm characterizations and
controller parametrizations for discrete-time systems", Int. J. Control 75(9), 2002; the
stability part is the condition of de Oliveira, Bernussou & Geromel, "A new discrete-time
robust stability condition", Systems & Control Letters 37, 1999). The Lyapunov matrix ``P``
and the slack ``G`` are separate, so with ``G_v`` fixed the conditions are LMIs in
``(K, P_v, W_v)`` with one ``P_v`` per vertex. Each iteration fixes ``G_v`` at the (slightly
regularised) controllability Gramian of the current gain at vertex v, for which the LMIs
hold at the current K, and solves one SDP for a new K: the current gain is feasible, so the
bound never increases (the two-step scheme of Peaucelle & Arzelier, "An efficient numerical
solution for H2 static output feedback synthesis", ECC 2001, here with vertex-dependent
Lyapunov matrices). The SDP holds the active vertices only; after every step all vertices
(and the interior check plants) are evaluated exactly in numpy, and vertices that the new
gain makes worse than the bound, or unstable, join the active set before the step is taken
again (cutting planes). The start is a gain of the minimum-norm method that passes the
full-loop acceptance (or k_e = 0 or the paper's gain when they pass).

Certificate of the result: per vertex a Lyapunov matrix ``P_v`` of the regularised equation
``P = A P A^T + B B^T + eps I`` checked in numpy (``P > 0``, residual ``> 0``): it proves
stability and ``J_v <= tr(C P_v C^T + D D^T)`` (the certified bound, within ~1e-6 of the
exact cost), plus the decay-margin certificate of
:func:`~rpb_opt.synthesis.robust.full_loop_certificate`. What is *not* certified: the
interior of the box (the sampled loop is not multi-affine; seeded plants are scanned and the
Monte Carlo validation reports the interior worst case next to the vertex bound).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rpb_opt.linalg import dlyap_doubling_batch, eigvals_batch
from rpb_opt.models.statespace import StateSpace
from rpb_opt.synthesis.certificate import Certificate, LMICheck, check_definite, combine
from rpb_opt.synthesis.lmi import SolveInfo
from rpb_opt.synthesis.robust import (
    AffineLoops,
    AffineSystem,
    AnalysisInputs,
    Candidate,
    SynthesisResult,
    SynthesisSpec,
    affine_factors,
    affine_loops,
    diagnose_certificate,
    error_lmi,
    full_loop_certificate,
    noise_variances,
    synthesise,
)

__all__ = [
    "FactoredLoop",
    "H2Loops",
    "H2Result",
    "H2Spec",
    "factor_loop",
    "h2_loops",
    "h2_costs",
    "synthesise_h2",
    "pareto_front",
    "gain_point",
    "channel_variances",
    "error_filter_loops",
    "sampled_decay_certificate",
    "lagrangian_hessian",
    "synthesise_compensator",
]


# ---------------------------------------------------------------------------------------
# The loop as an affine function of K, factored
# ---------------------------------------------------------------------------------------


@dataclass
class FactoredLoop:
    """Batched discrete system affine in the m x m gain through one factor:
    ``[[A, B], [C, D]](K) = [[A0, B0], [C0, D0]] + [[L_b], [L_d]] K [[R_c, R_e]]``."""

    A0: np.ndarray  # (N, n, n)
    B0: np.ndarray  # (N, n, nw)
    C0: np.ndarray  # (N, p, n)
    D0: np.ndarray  # (N, p, nw)
    Lb: np.ndarray  # (N, n, m)
    Ld: np.ndarray  # (N, p, m)
    Rc: np.ndarray  # (N, m, n)
    Re: np.ndarray  # (N, m, nw)

    @property
    def n(self) -> int:
        return self.A0.shape[-1]

    def at(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        K = np.asarray(K, float)
        LbK, LdK = self.Lb @ K, self.Ld @ K
        return (self.A0 + LbK @ self.Rc, self.B0 + LbK @ self.Re,
                self.C0 + LdK @ self.Rc, self.D0 + LdK @ self.Re)  # fmt: skip

    def subset(self, idx) -> FactoredLoop:
        return FactoredLoop(*(getattr(self, f)[idx] for f in
                              ("A0", "B0", "C0", "D0", "Lb", "Ld", "Rc", "Re")))  # fmt: skip

    def select(self, outputs: np.ndarray, inputs: np.ndarray, out_scale=None, in_scale=None):
        """Rows ``outputs`` (times ``out_scale``) and columns ``inputs`` (times ``in_scale``)."""
        so = np.ones(len(outputs)) if out_scale is None else np.asarray(out_scale, float)
        si = np.ones(len(inputs)) if in_scale is None else np.asarray(in_scale, float)
        return FactoredLoop(
            self.A0, self.B0[..., :, inputs] * si, so[:, None] * self.C0[..., outputs, :],
            so[:, None] * self.D0[..., outputs, :][..., :, inputs] * si, self.Lb,
            so[:, None] * self.Ld[..., outputs, :], self.Rc, self.Re[..., :, inputs] * si,
        )  # fmt: skip


def factor_loop(aff: AffineSystem, m: int, rtol: float = 1e-9) -> FactoredLoop:
    """The factored form of an affine loop (``u = k_e e_meas + ...``): ``R_c`` are the rows of
    ``e`` (:func:`~rpb_opt.synthesis.robust.affine_factors`), ``L_b``, ``R_e`` and ``L_d``
    follow by projection; the reconstruction of all m^2 unit-gain loops is checked."""
    Lb, Rc = affine_factors(aff, m)
    if aff.dA is None:  # kept factored (the same projections, computed on the way)
        return FactoredLoop(aff.A0, aff.B0, aff.C0, aff.D0, Lb, aff.Ld, Rc, aff.Re)
    N = aff.A0.shape[0]
    nw, p = aff.B0.shape[-1], aff.C0.shape[-2]
    Re = np.zeros((N, m, nw))
    Ld = np.zeros((N, p, m))
    for j in range(m):
        acc = np.zeros((N, nw))
        for i in range(m):
            li = Lb[:, :, i]
            acc += np.einsum("na,naw->nw", li, aff.dB[i * m + j]) / np.sum(li * li, -1)[:, None]
        Re[:, j, :] = acc / m
    for i in range(m):
        acc = np.zeros((N, p))
        for j in range(m):
            rj = Rc[:, j, :]
            acc += np.einsum("npa,na->np", aff.dC[i * m + j], rj) / np.sum(rj * rj, -1)[:, None]
        Ld[:, :, i] = acc / m
    f = FactoredLoop(aff.A0, aff.B0, aff.C0, aff.D0, Lb, Ld, Rc, Re)
    for k in range(m * m):
        K = np.zeros((m, m))
        K.flat[k] = 1.0
        got = f.at(K)
        want = (aff.A0 + aff.dA[k], aff.B0 + aff.dB[k], aff.C0 + aff.dC[k], aff.D0 + aff.dD[k])
        for g, w in zip(got, want, strict=True):
            scale = max(float(np.max(np.abs(w))), 1.0)
            if np.max(np.abs(g - w)) > rtol * scale * 1e3:
                raise ValueError("the loop is not of the form X0 + L K R in the gain k_e")
    return f


def _series(filt: StateSpace, loop: FactoredLoop, cols: list[int]) -> FactoredLoop:
    """Filter outputs into the loop inputs ``cols``; the filter input is the only input
    (states: filter, loop). Keeps the factored form."""
    N = loop.A0.shape[0]
    nf, n = filt.A.shape[0], loop.n
    bc = lambda M: np.broadcast_to(M, (N, *M.shape))  # noqa: E731
    b, d, re = loop.B0[..., :, cols], loop.D0[..., :, cols], loop.Re[..., :, cols]
    A0 = np.concatenate([np.concatenate([bc(filt.A), np.zeros((N, nf, n))], -1),
                         np.concatenate([b @ bc(filt.C), loop.A0], -1)], -2)  # fmt: skip
    B0 = np.concatenate([bc(filt.B), b @ bc(filt.D)], -2)
    C0 = np.concatenate([d @ bc(filt.C), loop.C0], -1)
    D0 = d @ bc(filt.D)
    Lb = np.concatenate([np.zeros((N, nf, loop.Lb.shape[-1])), loop.Lb], -2)
    Rc = np.concatenate([re @ bc(filt.C), loop.Rc], -1)
    Re = re @ bc(filt.D)
    return FactoredLoop(A0, B0, C0, D0, Lb, loop.Ld, Rc, Re)


@dataclass
class H2Loops:
    """The two channels of the cost at a batch of plants: ``noise`` (inputs: the noise
    channels at unit variance, outputs ``sqrt(w_u) u`` and ``sqrt(w_e) e``) and ``excitation``
    (input: the unit white input of the excitation filter, outputs ``sqrt(w_e) e``). ``full``
    is the whole sampled loop (for the spectral radius)."""

    noise: FactoredLoop | None
    excitation: FactoredLoop | None
    full: FactoredLoop
    m: int
    weights: tuple[float, float]

    def subset(self, idx) -> H2Loops:
        sub = lambda f: None if f is None else f.subset(idx)  # noqa: E731
        return H2Loops(sub(self.noise), sub(self.excitation), self.full.subset(idx), self.m,
                       self.weights)  # fmt: skip

    def channels(self) -> list[FactoredLoop]:
        return [c for c in (self.noise, self.excitation) if c is not None]


def h2_loops(
    loop: FactoredLoop,
    inputs: tuple[str, ...],
    outputs: tuple[str, ...],
    noise: tuple[float, float],
    excitation: StateSpace | None,
    weights: tuple[float, float],
    m: int,
) -> H2Loops:
    """Split a factored sampled loop into the cost channels (see :class:`H2Loops`)."""
    w_u, w_e = (float(w) for w in weights)
    ss = StateSpace(loop.A0[0], loop.B0[0], loop.C0[0], loop.D0[0], inputs, outputs, 1.0)
    std = np.sqrt(noise_variances(ss, *noise))
    iu = [outputs.index(f"u[{i}]") for i in range(m)]
    ie = [outputs.index(f"e[{i}]") for i in range(m)]
    n_cols = [k for k, s in enumerate(std) if s > 0]
    out_rows = np.array([*(iu if w_u > 0 else []), *(ie if w_e > 0 else [])], int)
    out_sc = np.array([*([np.sqrt(w_u)] * (m if w_u > 0 else 0)),
                       *([np.sqrt(w_e)] * (m if w_e > 0 else 0))])  # fmt: skip
    noise_ch = (
        loop.select(out_rows, np.array(n_cols), out_sc, std[n_cols])
        if n_cols and out_rows.size
        else None
    )
    exc_ch = None
    if excitation is not None and w_e > 0:
        cols = [inputs.index(o) for o in excitation.outputs]
        aug = _series(excitation, loop, cols)
        exc_ch = aug.select(np.array(ie), np.arange(aug.B0.shape[-1]), [np.sqrt(w_e)] * m)
    return H2Loops(noise_ch, exc_ch, loop, m, (w_u, w_e))


class _GramianMemo:
    """The Gramians of the last few (A, B, reg) batches, found by content (the arrays are
    compared byte for byte): the cost at the final gain, its vertex certificate and its
    worst-case point solve the same equations (the cost channels' A and B do not depend on
    the weights). Bounded by bytes; thread safe."""

    min_batch = 64  # smaller batches (the active vertices, the Hessian's) are not kept

    def __init__(self, max_bytes: int = 64 * 2**20) -> None:
        self.max_bytes, self._lock, self._items = max_bytes, threading.Lock(), []

    @staticmethod
    def _key(A: np.ndarray, B: np.ndarray, reg: float) -> tuple:
        return (A.shape, B.shape, float(reg), float(np.sum(A)), float(np.sum(B)))

    def get(self, A: np.ndarray, B: np.ndarray, reg: float) -> np.ndarray | None:
        key = self._key(A, B, reg)
        with self._lock:
            for i, (k, a, b, P) in enumerate(self._items):
                if k == key and _same_bits(a, A) and _same_bits(b, B):
                    self._items.append(self._items.pop(i))
                    return P
        return None

    def put(self, A: np.ndarray, B: np.ndarray, reg: float, P: np.ndarray) -> None:
        size = A.nbytes + B.nbytes + P.nbytes
        if size > self.max_bytes:
            return
        P.setflags(write=False)
        with self._lock:
            self._items.append((self._key(A, B, reg), A.copy(), B.copy(), P))
            size = lambda: sum(a.nbytes + b.nbytes + p.nbytes for _, a, b, p in self._items)  # noqa: E731
            while size() > self.max_bytes:
                self._items.pop(0)


_GRAMIANS = _GramianMemo()


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal shapes, dtypes and bytes (signed zeros and NaN payloads included)."""
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _gramians(A: np.ndarray, B: np.ndarray, reg: float = 0.0) -> np.ndarray:
    """Controllability Gramians ``P = A P A^T + B B^T (+ reg I)`` of a batch (doubling, the
    batch spread over the cores); those of large batches are read-only (shared through the
    memo)."""
    memo = A.ndim == 3 and A.shape[0] >= _GRAMIANS.min_batch  # the vertex batches
    P = _GRAMIANS.get(A, B, reg) if memo else None
    if P is not None:
        return P
    Q = B @ np.swapaxes(B, -1, -2)
    if reg:
        Q = Q + reg * np.eye(A.shape[-1])
    P = dlyap_doubling_batch(A, Q)
    if memo:
        _GRAMIANS.put(A, B, reg, P)
    return P


def h2_costs(loops: H2Loops, K: np.ndarray, radius: np.ndarray | None = None) -> np.ndarray:
    """Exact cost J(K, theta) per plant (discrete Lyapunov, doubling); inf where the
    sampled loop is not stable. ``radius``: the spectral radii, when the caller has them."""
    A = loops.full.at(K)[0]
    rho = np.abs(eigvals_batch(A)).max(-1) if radius is None else np.asarray(radius)
    J = np.full(A.shape[0], np.inf)
    st = rho < 1
    if not st.any():
        return J
    Js = np.zeros(int(st.sum()))
    for ch in loops.channels():
        Ac, Bc, Cc, Dc = ch.subset(st).at(K)
        P = _gramians(Ac, Bc)
        Js += np.trace(Cc @ P @ np.swapaxes(Cc, -1, -2) + Dc @ np.swapaxes(Dc, -1, -2),
                       axis1=-2, axis2=-1)  # fmt: skip
    J[st] = Js
    return J


# ---------------------------------------------------------------------------------------
# Exact cost gradient and the convex step
# ---------------------------------------------------------------------------------------


def h2_cost_gradient(loops: H2Loops, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J(K, theta) and dJ/dK per plant (all must be stable), from the controllability
    Gramian P = A P A^T + B B^T and the observability Gramian Y = A^T Y A + C^T C:
    ``dJ = 2 <dA, Y A P> + 2 <dB, Y B> + 2 <dC, C P> + 2 <dD, D>`` with
    ``dA = L_b dK R_c``, ``dB = L_b dK R_e``, ``dC = L_d dK R_c``, ``dD = L_d dK R_e``."""
    N = loops.full.A0.shape[0]
    m = loops.m
    J = np.zeros(N)
    g = np.zeros((N, m, m))
    tT = lambda X: np.swapaxes(X, -1, -2)  # noqa: E731
    for ch in loops.channels():
        A, B, C, D = ch.at(K)
        P = _gramians(A, B)
        Y = _gramians(tT(A), tT(C))
        J += np.trace(C @ P @ tT(C) + D @ tT(D), axis1=-2, axis2=-1)
        g += 2 * (tT(ch.Lb) @ (Y @ A @ P @ tT(ch.Rc) + Y @ B @ tT(ch.Re))
                  + tT(ch.Ld) @ (C @ P @ tT(ch.Rc) + D @ tT(ch.Re)))  # fmt: skip
    return J, g


def lagrangian_hessian(
    loops: H2Loops, K: np.ndarray, lam: np.ndarray, step: float = 1e-5
) -> np.ndarray:
    """Hessian of ``sum_v lam_v J(K, theta_v)`` with respect to vec(K) (row-major), by
    forward differences of the exact gradients (:func:`h2_cost_gradient`), all m^2
    perturbed gains of all plants in one batched evaluation; symmetrised."""
    K = np.asarray(K, float)
    m = loops.m
    nk = m * m
    N = loops.full.A0.shape[0]
    hk = step * max(float(np.max(np.abs(K))), 1.0)
    g0 = h2_cost_gradient(loops, K)[1].reshape(N, nk)
    E = np.eye(nk).reshape(nk, m, m)
    Kb = K + hk * np.tile(E, (N, 1, 1))  # plant v, entry k at row v * nk + k
    g1 = h2_cost_gradient(loops.subset(np.repeat(np.arange(N), nk)), Kb)[1]
    Hv = (g1.reshape(N, nk, nk) - g0[:, None, :]) / hk  # [v, k, j] = d g_j / d K_k
    Hs = np.einsum("v,vkj->kj", np.asarray(lam, float), Hv)
    return 0.5 * (Hs + Hs.T)


def _bfgs_update(H: np.ndarray | None, s: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """Powell-damped BFGS update of a Hessian estimate (stays positive definite); the
    first update starts from (y^T s / s^T s) I."""
    ss = float(s @ s)
    if ss <= 0:
        return H
    if H is None:
        ys = float(y @ s)
        if ys <= 0:
            return None
        H = (ys / ss) * np.eye(len(s))
    Hs_ = H @ s
    sHs = float(s @ Hs_)
    ys = float(y @ s)
    th = 1.0 if ys >= 0.2 * sHs else 0.8 * sHs / (sHs - ys)
    r = th * y + (1 - th) * Hs_
    return H - np.outer(Hs_, Hs_) / sHs + np.outer(r, r) / float(s @ r)


def _psd_part(H: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (H + H.T))
    return (V * np.maximum(w, 0.0)) @ V.T


class ConvexStep:
    """The convex step of one iteration (prox-linear for a maximum of smooth costs, with the
    binding stability margins linearised)::

        min_{dK, t}  t + rho/2 ||dK||_F^2
        s.t.  t >= J_v + <g_v, dK>        (the worst vertices v)
              h_p + <a_p, dK> <= 0         (the plants p closest to the decay limit)

    in units where the current worst cost is 1 and the gain scale is 1; ``h`` is the decay
    margin (sampled ``ln(rho)/dt`` or continuous max real part, plus the required decay) and
    ``a`` its eigenvalue derivative. A QP of m^2 + 1 variables in Clarabel's own interface:
    built once, each repeated solve only updates its data (no modelling layer in between)."""

    def __init__(self, n_active: int, n_margin: int, m: int, solver: str = "clarabel") -> None:
        self.n_active, self.n_margin, self.m = n_active, n_margin, m
        self.solver = "clarabel"
        self._solver = None  # built at the first solve, then only its data are updated
        nk = m * m
        rows = n_active + n_margin
        r, c = np.nonzero(np.ones((rows, nk + 1)))
        self._rc = (r, c)  # dense pattern of A (column-major order, as CSC stores it)
        self._order = np.lexsort((r, c))
        # dense upper triangle of the dK block of P (CSC order: column by column)
        pc, pr = zip(*[(j, i) for j in range(nk) for i in range(j + 1)], strict=True)
        self._prc = (np.array(pr, int), np.array(pc, int))
        self.duals: np.ndarray | None = None  # multipliers of the cost cuts (last solve)
        self.margin_duals: np.ndarray | None = None  # and of the margin rows

    def solve(
        self,
        J: np.ndarray,
        g: np.ndarray,
        h: np.ndarray,
        a: np.ndarray,
        rho: float,
        hessian: np.ndarray | None = None,
    ):
        """One step; ``hessian`` (m^2 x m^2, positive semidefinite, same units) adds the
        curvature of the Lagrangian, ``t + 1/2 dK^T (H + rho I) dK`` (a sequential-QP
        step for the maximum of smooth costs); without it the step is prox-linear."""
        import clarabel
        import scipy.sparse as sp

        nk = self.m * self.m
        g = np.asarray(g, float).reshape(len(J), nk)
        a = np.asarray(a, float).reshape(len(h), nk)
        t0 = time.perf_counter()
        # z = [dK, t]; s = b - A z >= 0
        A = np.zeros((len(J) + len(h), nk + 1))
        A[: len(J), :nk], A[: len(J), nk] = g, -1.0
        A[len(J) :, :nk] = a
        b = np.concatenate([-np.asarray(J, float), -np.asarray(h, float)])
        r, c = self._rc
        Pm = float(rho) * np.eye(nk)
        if hessian is not None:
            Pm = Pm + 0.5 * (hessian + hessian.T)
        pv = Pm[self._prc]  # explicit zeros kept: the pattern never changes
        if self._solver is None:
            st = clarabel.DefaultSettings()
            st.verbose = False
            st.presolve_enable = False  # keep the pattern fixed for data updates
            P = sp.csc_matrix((pv, self._prc), shape=(nk + 1, nk + 1))
            P.sort_indices()
            Asp = sp.csc_matrix((A[r, c], (r, c)), shape=A.shape)
            q = np.r_[np.zeros(nk), 1.0]
            cones = [clarabel.NonnegativeConeT(len(b))]
            self._solver = clarabel.DefaultSolver(P, q, Asp, b, cones, st)
        else:
            o = self._order
            self._solver.update(P=pv, A=A[r[o], c[o]], b=b)
        sol = self._solver.solve()
        wall = time.perf_counter() - t0
        status = "optimal" if str(sol.status) == "Solved" else str(sol.status).lower()
        info = SolveInfo(status, "clarabel", float(sol.solve_time), wall, float(sol.obj_val))
        if status != "optimal":
            return None, float("nan"), info
        z = np.asarray(sol.x)
        self.duals = np.asarray(sol.z)[: len(J)].copy()
        self.margin_duals = np.asarray(sol.z)[len(J) :].copy()
        return z[:nk].reshape(self.m, self.m), float(z[nk]), info


def _margin_gradients(A: np.ndarray, Lb: np.ndarray, Rc: np.ndarray, sampled: bool, dt: float):
    """Decay margin of each plant's dominant eigenvalue (sampled: ln|z|/dt, continuous: Re s)
    and its derivative with respect to K: ``d lambda = w^H L_b dK R_c v / (w^H v)``."""
    import scipy.linalg

    h = np.zeros(A.shape[0])
    a = np.zeros((A.shape[0], Lb.shape[-1], Rc.shape[-2]))
    for k in range(A.shape[0]):
        lam, W, V = scipy.linalg.eig(A[k], left=True, right=True)
        i = int(np.argmax(np.abs(lam) if sampled else lam.real))
        w, v = W[:, i], V[:, i]
        dl = np.outer(np.conj(w) @ Lb[k], Rc[k] @ v) / (np.conj(w) @ v)
        if sampled:
            h[k] = np.log(np.abs(lam[i])) / dt
            a[k] = np.real(np.conj(lam[i]) * dl) / (np.abs(lam[i]) ** 2 * dt)
        else:
            h[k] = lam[i].real
            a[k] = np.real(dl)
    return h, a


def _scaling(P: np.ndarray) -> np.ndarray:
    d = np.sqrt(np.maximum(np.diagonal(P, axis1=-2, axis2=-1), 0.0))
    d = np.maximum(d, 1e-9 * d.max(-1, keepdims=True) + 1e-300)
    return d  # (N, n)


# ---------------------------------------------------------------------------------------
# Synthesis
# ---------------------------------------------------------------------------------------


@dataclass
class H2Spec:
    """Settings of :func:`synthesise_h2` (the rest comes from the SynthesisSpec)."""

    noise_weight: float = 1.0
    accuracy_weight: float = 1.0
    max_iterations: int = 60
    rtol: float = 1e-4  # stop when the worst-vertex cost improves by less than this
    active_vertices: int = 16  # worst vertices linearised in each convex step
    margin_plants: int = 8  # plants closest to the decay limit linearised (per loop kind)
    regularisation: float = 1e-9  # eps of the certificate's Lyapunov equation (Gramian ~ I)
    decay_margin: float = 0.2  # iterates keep (1 + this) x full_loop_decay (+0.1 1/s)
    newton: bool = True  # curvature of the Lagrangian in the step (False: prox-linear)
    hessian: str = "exact"  # "exact" (finite differences of exact gradients) or "bfgs"


@dataclass
class H2Result(SynthesisResult):
    """A :class:`SynthesisResult` (``k_e``, ``certificate``, ``as_dict``) with the H2 data:
    the worst-vertex cost and bound, the iterations and the worst-case RMS values."""

    method: str = "h2"
    weights: tuple[float, float] = (1.0, 1.0)
    bound: float = float("nan")  # certified bound of max_v J (Lyapunov certificate)
    worst_cost: float = float("nan")  # exact max_v J
    start_cost: float = float("nan")  # exact max_v J of the start gain
    iterations: list[dict] = field(default_factory=list)
    start: dict = field(default_factory=dict)
    point: dict = field(default_factory=dict)

    def as_dict(self, with_matrices: bool = False) -> dict:
        d = super().as_dict(with_matrices)
        d.update(method=self.method, weights=list(self.weights), bound=self.bound,
                 worst_cost=self.worst_cost, start_cost=self.start_cost,
                 iterations=self.iterations, start=self.start, point=self.point)  # fmt: skip
        return d


@dataclass
class _Setting:
    """Everything a synthesis at given weights needs, computed once per box."""

    inp: AnalysisInputs
    spec: SynthesisSpec
    affC: AffineLoops  # vertices + check samples
    nV: int
    loop: FactoredLoop  # sampled, vertices + samples
    cont_check: bool = True
    cont_factors: tuple[np.ndarray, np.ndarray] | None = None

    def margins(self, K: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Decay margins and their K-derivatives at the k plants with the smallest sampled
        margin (and, with the continuous check, the k with the smallest continuous one)."""
        Ad = self.loop.at(K)[0][: self.nV]
        ac, rs = self._eig(K, vertices=True)
        idx = np.argsort(-rs)[:k]
        h, a = _margin_gradients(Ad[idx], self.loop.Lb[idx], self.loop.Rc[idx], True,
                                 self.affC.dt)  # fmt: skip
        if not self.cont_check:
            return h, a
        Ac = self.affC.continuous.A(K)[: self.nV]
        Bk, Ck = self.cont_factors if self.cont_factors is not None else (None, None)
        jdx = np.argsort(-ac)[:k]
        hc, a_c = _margin_gradients(Ac[jdx], Bk[jdx], Ck[jdx], False, self.affC.dt)
        return np.concatenate([h, hc]), np.concatenate([a, a_c])

    def loops(self, weights) -> H2Loops:
        s = self.affC.sampled
        return h2_loops(self.loop, s.inputs, s.outputs, self.inp.noise, self.inp.excitation,
                        weights, self.affC.m)  # fmt: skip

    def _eig(self, K: np.ndarray, vertices: bool = False) -> tuple[np.ndarray, np.ndarray]:
        key = (np.asarray(K, float).tobytes(), vertices)
        cache = self.__dict__.setdefault("_eig_cache", {})
        if key not in cache:
            kv = (key[0], True)
            if not vertices and kv in cache:  # the vertices are known: the samples only
                ac_v, rs_v = cache[kv]
                ac_s, rs_s = self._radii(K, slice(self.nV, None))
                cache[key] = (np.concatenate([ac_v, ac_s]), np.concatenate([rs_v, rs_s]))
            else:
                cache.clear()
                ac, rs = self._radii(K, slice(0, self.nV if vertices else None))
                cache[key] = (ac, rs)
                if not vertices:
                    cache[kv] = (ac[: self.nV], rs[: self.nV])
        return cache[key]

    def _radii(self, K: np.ndarray, sl) -> tuple[np.ndarray, np.ndarray]:
        """Continuous spectral abscissa and sampled spectral radius at the plants ``sl``."""
        f = self.loop
        Ad = f.A0[sl] + f.Lb[sl] @ np.asarray(K, float) @ f.Rc[sl]
        rs = np.abs(eigvals_batch(Ad)).max(-1)
        ac = np.full_like(rs, -np.inf)
        if self.cont_check:
            Bk, Ck = self.cont_factors
            Ac = self.affC.continuous.A0[sl] + Bk[sl] @ np.asarray(K, float) @ Ck[sl]
            ac = eigvals_batch(Ac).real.max(-1)
        if isinstance(sl, slice) and sl.start in (0, None):
            self._watch_worst(ac[: self.nV], rs[: self.nV])
        return ac, rs

    def _watch_worst(self, ac: np.ndarray, rs: np.ndarray, k: int = 4) -> None:
        """Remember the vertices with the smallest decay margins of the last full evaluation
        (sampled and continuous): a nearby gain that fails, fails there first."""
        w = np.argsort(-rs)[:k]
        if self.cont_check:
            w = np.concatenate([w, np.argsort(-ac)[:k]])
        self.__dict__["_watch"] = np.unique(w)

    def rejects(self, K: np.ndarray, decay: float | None = None, sampled_only: bool = False):
        """True if ``K`` misses the decay at one of the watched vertices (those that bound
        the margin at the last full evaluation). A necessary condition of
        :meth:`accept` ``(K, decay, vertices=True)`` on a few plants, the same matrices and
        the same test: where it rejects, the full evaluation rejects too, and is skipped."""
        w = self.__dict__.get("_watch")
        if w is None or w.size == 0:
            return False
        d = self.spec.full_loop_decay if decay is None else decay
        K = np.asarray(K, float)
        f = self.loop
        rs = np.abs(np.linalg.eigvals(f.A0[w] + f.Lb[w] @ K @ f.Rc[w])).max(-1)
        if not np.all(rs < np.exp(-d * self.affC.dt)):
            return True
        if sampled_only or not self.cont_check:
            return False
        Bk, Ck = self.cont_factors
        ac = np.linalg.eigvals(self.affC.continuous.A0[w] + Bk[w] @ K @ Ck[w]).real.max(-1)
        return not bool(np.all(ac < -d))

    def vertex_radius_ok(self, K: np.ndarray) -> bool:
        """The cheapest necessary part of :meth:`accept`: the sampled decay at the vertices
        (rejects most candidates before the continuous loop and the interior plants)."""
        if self.rejects(K, sampled_only=True):
            return False
        rs = np.abs(eigvals_batch(self.loop.subset(np.arange(self.nV)).at(K)[0])).max(-1)
        ok = rs < np.exp(-self.spec.full_loop_decay * self.affC.dt)
        if not np.all(ok):  # watch the vertex that failed, too
            w = self.__dict__.get("_watch", np.zeros(0, int))
            self.__dict__["_watch"] = np.union1d(w, [int(np.argmax(rs))])
        return bool(np.all(ok))

    def accept(self, K: np.ndarray, decay: float | None = None, vertices: bool = False):
        """Full-loop acceptance (as the minimum-norm method): decay at the vertices and the
        interior check plants (``vertices``: at the vertices only)."""
        d = self.spec.full_loop_decay if decay is None else decay
        ac, rs = self._eig(K, vertices)
        ok = (rs < np.exp(-d * self.affC.dt)) & (ac < -d)
        return bool(np.all(ok)), ac, rs


def setting(inp: AnalysisInputs, spec: SynthesisSpec) -> _Setting:
    box = inp.box
    V = box.vertex_coords()
    S = box.sample_coords(spec.check_samples, spec.seed + 1)
    affC = affine_loops(inp.family, box.params(np.vstack([V, S])))
    return _Setting(inp, spec, affC, V.shape[0], factor_loop(affC.sampled, affC.m),
                    cont_factors=affine_factors(affC.continuous, affC.m))  # fmt: skip


def start_gain(st: _Setting) -> tuple[np.ndarray | None, dict]:
    """A gain passing the full-loop acceptance: k_e = 0, the paper's gain, or the first
    accepted gain of the minimum-norm method's decay-rate grid."""
    fam, spec = st.inp.family, st.spec
    m = st.affC.m
    for name, K in (("k_e = 0", np.zeros((m, m))), ("pole placement", fam.pole_placement_gain())):
        # the vertices first: where they fail, the check plants need not be evaluated
        if not st.rejects(K) and st.accept(K, vertices=True)[0] and st.accept(K)[0]:
            return np.asarray(K, float), {"start": name}
    sf, _ = error_lmi(fam, st.inp.box, spec)
    top = max(spec.alpha_top, spec.decay_rate * 1.0001)
    for a in np.geomspace(spec.decay_rate, top, spec.grid_points):
        res = sf.solve(float(a))
        if not res.ok:
            break
        if st.vertex_radius_ok(res.K) and st.accept(res.K)[0]:
            return res.K, {"start": "minimum-norm LMI gain", "decay_rate": float(a)}
    return None, {"start": None}


def _vertex_certificate(
    loops: H2Loops, K: np.ndarray, reg: float
) -> tuple[Certificate, np.ndarray]:
    """Per vertex and channel: P from P = A P A^T + B B^T + eps I (scaled states) checked in
    numpy (P > 0, P - A P A^T - B B^T > 0), so rho(A) < 1 and the channel's cost is at most
    tr(C P C^T + D D^T). Returns the certificate and the certified bound per vertex."""
    t0 = time.perf_counter()
    cert = Certificate("h2_vertices", "lyapunov_equation", "numpy", 0.0)
    N = loops.full.A0.shape[0]
    bound = np.zeros(N)
    rho = np.abs(eigvals_batch(loops.full.at(K)[0])).max(-1)
    if np.any(rho >= 1):  # no Lyapunov matrix exists: the certificate fails
        for v in np.where(rho >= 1)[0]:
            cert.checks.append(LMICheck(f"h2_stable[{v}]", "pos", 1.0 - float(rho[v]), 1.0))
        cert.solve_time_s = time.perf_counter() - t0
        return cert, np.full(N, np.inf)
    for c, ch in enumerate(loops.channels()):
        A, B, C, D = ch.at(K)
        n = A.shape[-1]
        # coordinates in which the Gramian is ~I (diagonal scaling, then its Cholesky
        # factor): there ||A|| <= 1 and the residual check is well conditioned
        d = _scaling(_gramians(A, B))
        As, Bs = A * d[:, None, :] / d[:, :, None], B / d[:, :, None]
        P1 = _gramians(As, Bs, 1e-10)
        tol = 100 * n * np.finfo(float).eps
        # batched over the vertices (the same checks as one vertex at a time)
        T = d[:, :, None] * np.linalg.cholesky(0.5 * (P1 + np.swapaxes(P1, -1, -2)))
        Ti = np.linalg.inv(T)
        At, Bt, Ct = Ti @ A @ T, Ti @ B, C @ T
        P = dlyap_doubling_batch(At, Bt @ np.swapaxes(Bt, -1, -2) + reg * np.eye(n))
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
        R = P - At @ P @ np.swapaxes(At, -1, -2) - Bt @ np.swapaxes(Bt, -1, -2)
        nP = np.linalg.norm(P, 2, axis=(-2, -1))
        evP = np.linalg.eigvalsh(P)
        lam = np.linalg.eigvalsh(0.5 * (R + np.swapaxes(R, -1, -2)))[:, 0]
        grow = np.linalg.norm(At, 2, axis=(-2, -1)) ** 2 + 1.0
        fin = np.all(np.isfinite(P), axis=(-2, -1))
        for v in range(N):
            if fin[v]:
                nrm = float(np.max(np.abs(evP[v])))
                cert.checks.append(LMICheck(f"P_h2[{c},{v}]", "pos", float(evP[v, 0]), nrm, tol))
            else:
                cert.checks.append(check_definite(f"P_h2[{c},{v}]", P[v], "pos", tol))
            cert.checks.append(
                LMICheck(f"h2_lyapunov[{c},{v}]", "pos", float(lam[v]), float(grow[v] * nP[v]), tol)
            )
        bound += np.trace(Ct @ P @ np.swapaxes(Ct, -1, -2) + D @ np.swapaxes(D, -1, -2),
                          axis1=-2, axis2=-1)  # fmt: skip
    cert.solve_time_s = time.perf_counter() - t0
    cert.notes.append(
        f"H2 cost certified at each of {N} vertices by a Lyapunov matrix of the regularised "
        f"equation (eps = {reg:g} relative, scaled states); not on the box interior"
    )
    return cert, bound


def sampled_decay_certificate(Ad: np.ndarray, decay: float, dt: float) -> Certificate:
    """rho(A_d) < exp(-decay dt) at every plant: with D = A_d / r in balanced coordinates,
    P = D P D^T + I checked in numpy (P > 0 and P - D P D^T > 0 beyond rounding)."""
    import scipy.linalg

    t0 = time.perf_counter()
    cert = Certificate("sampled_decay", "lyapunov_equation", "scipy", 0.0)
    r = np.exp(-decay * dt)
    n = Ad.shape[-1]
    tol = 100 * n * np.finfo(float).eps
    for v in range(Ad.shape[0]):
        _, (sc, _) = scipy.linalg.matrix_balance(Ad[v] - np.eye(n), permute=False, separate=True)
        D = (Ad[v] * sc[None, :] / sc[:, None]) / r  # T^-1 A T, T = diag(sc)
        try:
            P = scipy.linalg.solve_discrete_lyapunov(D, np.eye(n))
        except (np.linalg.LinAlgError, ValueError):
            P = np.full((n, n), np.nan)
        cert.checks.append(check_definite(f"P_sampled[{v}]", P, "pos", tol))
        if not np.all(np.isfinite(P)):
            cert.checks.append(LMICheck(f"lyapunov_sampled[{v}]", "pos", float("nan"), 1.0, tol))
            continue
        R = P - D @ P @ D.T
        lam = float(np.linalg.eigvalsh(0.5 * (R + R.T))[0])
        grow = (float(np.linalg.norm(D, 2)) ** 2 + 1.0) * float(np.linalg.norm(P, 2))
        cert.checks.append(LMICheck(f"lyapunov_sampled[{v}]", "pos", lam, grow, tol))
    cert.solve_time_s = time.perf_counter() - t0
    cert.notes.append(f"sampled decay {decay:g} 1/s at {Ad.shape[0]} vertices (Lyapunov)")
    return cert


def synthesise_h2(
    inp: AnalysisInputs,
    spec: SynthesisSpec,
    box_info: dict | None = None,
    h2: H2Spec | None = None,
    K0: np.ndarray | None = None,
    st: _Setting | None = None,
    on_gain: Callable[[np.ndarray], Any] | None = None,
) -> H2Result:
    """Iterated extended-LMI H2 synthesis (module docstring) at the weights of ``h2``.
    ``on_gain``: called with (a copy of) the resulting gain as soon as it is fixed, before
    its certificates are computed (e.g. to start its analyses beside them)."""
    t_start = time.perf_counter()
    h2 = h2 or H2Spec(spec.noise_weight, spec.accuracy_weight)
    st = st or setting(inp, spec)
    box_info = dict(box_info or {})
    weights = (h2.noise_weight, h2.accuracy_weight)
    if weights[0] <= 0 and weights[1] <= 0:
        raise ValueError("noise_weight and accuracy_weight cannot both be 0")
    allL = st.loops(weights)
    L = allL.subset(np.arange(st.nV))
    if not L.channels():
        raise ValueError("the cost is zero for every gain: give noise or an excitation")
    start_info: dict = {}
    if K0 is None or not st.accept(K0)[0]:
        K0, start_info = start_gain(st)
    else:
        start_info = {"start": "given"}
    if K0 is None:
        old = synthesise(inp, spec, box_info)  # the minimum-norm method's diagnosis
        return H2Result(False, None, None, old.certificate, old.candidates, old.diagnosis,
                        time.perf_counter() - t_start, old.box_info, weights=weights,
                        start=start_info)  # fmt: skip
    K = np.asarray(K0, float)
    J = h2_costs(L, K)
    jmax = float(J.max())
    iters = [{"iteration": 0, "worst_cost": jmax, "time_s": time.perf_counter() - t_start}]
    cands = [Candidate(float("nan"), True, K.copy(), accepted=True, objective=jmax)]
    kap = max(float(np.max(np.abs(K))), 1.0)  # gain scale of the step
    nact = min(h2.active_vertices, st.nV)
    nmar = min(h2.margin_plants, st.nV)  # the margins are linearised at the vertices
    n_c = nmar if st.cont_check else 0
    step = ConvexStep(nact, nmar + n_c, L.m, spec.solver)
    hscale = max(spec.full_loop_decay, 1.0)
    d_it = (1.0 + h2.decay_margin) * spec.full_loop_decay + 0.1  # decay kept by the iterates
    rho = None
    j_start = jmax
    lam: dict[int, float] = {}  # multipliers of the cost cuts at the last step
    # the Lagrangian's curvature: exact (finite differences of exact gradients, m^2 per
    # step at the binding vertices) or quasi-Newton (BFGS; on the 6-line RPB it took more
    # steps to a 28 % higher cost than the exact curvature)
    hess = h2.hessian if h2.newton else "none"
    prev: dict | None = None
    Hq: np.ndarray | None = None
    for it in range(1, h2.max_iterations + 1):
        active = np.argsort(-J)[:nact]
        Ja, ga = h2_cost_gradient(L.subset(active), K)
        ga = ga * kap / jmax  # d(J / jmax) / d(K / kap)
        Hs = None
        if hess == "exact":  # curvature of the Lagrangian at the vertices binding last
            lv = {v: w for v, w in lam.items() if w > 1e-3} or {int(active[0]): 1.0}
            idx, w = np.array(list(lv)), np.array(list(lv.values()))
            Hs = lagrangian_hessian(L.subset(idx), K, w / w.sum()) * kap**2 / jmax
        elif hess == "bfgs" and prev is not None:  # damped BFGS on the same Lagrangian
            idx, w = prev["idx"], prev["w"]
            gl = np.einsum("v,vij->ij", w, h2_cost_gradient(L.subset(idx), K)[1]).ravel()
            Hq = _bfgs_update(Hq, (K - prev["K"]).ravel(), gl - prev["g"])
            Hs = None if Hq is None else Hq * kap**2 / jmax
        h, a = st.margins(K, nmar)
        h, a = np.minimum(h + d_it, 0.0) / hscale, a * kap / hscale  # never worse than now
        if Hs is not None:
            # (the eigenvalue margins' own curvature is left out: the dominant eigenvalue
            # switches between plants and modes, and its finite-difference Hessian, tried,
            # made the steps worse)
            Hs = _psd_part(Hs)
        _, ac0, rs0 = st.accept(K, vertices=True)
        dm = -max(float(ac0.max()), float(np.log(rs0.max())) / st.affC.dt)
        d_acc = max(spec.full_loop_decay, min(d_it, 0.999 * dm))
        if rho is None:  # first step: a 10 % change of the gain along the steepest vertex
            rho = 10.0 * float(np.max(np.linalg.norm(ga.reshape(nact, -1), axis=1)))
            if Hs is not None:  # with curvature: a small Levenberg-Marquardt term
                rho = max(1e-2 * float(np.linalg.eigvalsh(Hs)[-1]), 1e-3 * rho)
        rec: dict[str, Any] = {"iteration": it, "active": int(nact)}
        taken = False
        for _ in range(12):
            dK, model, info = step.solve(Ja / jmax, ga, h, a, rho, Hs)
            rec.setdefault("solver_time_s", 0.0)
            rec["solver_time_s"] += info.solve_time_s
            rec.setdefault("wall_s", 0.0)
            rec["wall_s"] += info.wall_time_s
            if dK is None:
                break
            Kn = K + kap * dK
            curv = 0.0 if Hs is None else 0.5 * float(dK.ravel() @ Hs @ dK.ravel())
            predicted = 1.0 - model - curv  # decrease the model promises (units of jmax)
            if predicted <= 1e-12:
                break
            if st.rejects(Kn, d_acc):  # fails at a watched vertex: no full evaluation
                rho *= 4.0
                continue
            ok_n, _, rs_n = st.accept(Kn, d_acc, vertices=True)
            if not ok_n:
                rho *= 4.0
                continue
            Jn = h2_costs(L, Kn, rs_n)  # the radii of the acceptance, not recomputed
            actual = 1.0 - float(Jn.max()) / jmax if np.all(np.isfinite(Jn)) else -np.inf
            if actual > 0.1 * predicted:
                taken = True
                lam = {int(v): float(x) for v, x in zip(active, step.duals, strict=True)}
                keep = step.duals > 1e-3
                if hess == "bfgs" and keep.any():
                    wk = step.duals[keep] / step.duals[keep].sum()
                    g_raw = ga[keep] * jmax / kap
                    prev = {"idx": active[keep], "w": wk, "K": K.copy(),
                            "g": np.einsum("v,vij->ij", wk, g_raw).ravel()}  # fmt: skip
                shrink = 0.1 if Hs is not None else 0.5  # a curved model is trusted sooner
                rho = rho * (shrink if actual > 0.75 * predicted else 1.0)
                break
            rho *= 4.0
        if not taken:
            rec["stop"] = "no accepted improvement (stationary)"
            iters.append(rec)
            break
        rel = (jmax - float(Jn.max())) / jmax
        K, J, jmax = Kn, Jn, float(Jn.max())
        rec.update(worst_cost=jmax, rho=rho, time_s=time.perf_counter() - t_start)
        iters.append(rec)
        cands.append(Candidate(float("nan"), True, K.copy(), accepted=True, objective=jmax))
        if rel < h2.rtol:
            rec["stop"] = "converged"
            break
    # the interior check plants, for the result only (iterates are checked at the vertices):
    # back off along the iterates (each one a lower worst-vertex cost) to the last that passes
    ok, ac, rs = st.accept(K)
    if not ok:
        for i in range(len(cands) - 2, -1, -1):
            c = cands[i]
            if st.accept(c.K)[0]:
                iters.append({"backed_off_to_cost": c.objective,
                              "reason": "interior check plants"})  # fmt: skip
                cands = cands[: i + 1]
                K, jmax = c.K.copy(), c.objective
                break
        ok, ac, rs = st.accept(K)
    if on_gain is not None:
        on_gain(K.copy())
    vcert, vbound = _vertex_certificate(L, K, h2.regularisation)
    if st.cont_check:
        full = full_loop_certificate(st.affC.subset(np.arange(st.nV)), K, spec.full_loop_decay)
    else:  # a loop with a compensator: its own sampled loop, no continuous counterpart
        full = sampled_decay_certificate(st.loop.subset(np.arange(st.nV)).at(K)[0],
                                         spec.full_loop_decay, st.affC.dt)  # fmt: skip
    cert = combine("robust_k_e_h2", [vcert, full])
    cert.notes.append(
        f"interior scan of {st.affC.params.shape[0] - st.nV} seeded plants: worst max real "
        f"part {float(ac.max()):.4g} 1/s, worst spectral radius {float(rs.max()):.8f}"
    )
    cert.matrices["k_e"] = K
    c_last = cands[-1]
    c_last.max_real, c_last.spectral_radius = float(ac.max()), float(rs.max())
    pt = gain_point(st, K)
    c_last.u_noise, c_last.e_total = pt["u_noise_rms_worst"], pt["e_rms_worst"]
    success = bool(ok and cert.ok)
    diag = None
    if not success:
        diag = diagnose_certificate(cert, c_last, spec)
    box_info["error_polytope_exact"] = bool(
        box_info.get("multiaffine_error_M", 1.0) is not None
        and box_info.get("multiaffine_error_M", 1.0) <= 1e-9
    )
    return H2Result(success, K, None, cert, cands, diag, time.perf_counter() - t_start,
                    box_info, weights=weights, bound=float(vbound.max()), worst_cost=jmax,
                    start_cost=j_start, iterations=iters, start=start_info, point=pt)  # fmt: skip


def channel_variances(loops: H2Loops, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per plant and channel: var(u | noise) and var(e | excitation and noise), NaN where the
    sampled loop is unstable. ``loops`` must carry the weights (1, 1)."""
    m = loops.m
    A = loops.full.at(K)[0]
    st = np.abs(eigvals_batch(A)).max(-1) < 1
    N = A.shape[0]
    vu, ve = np.full((N, m), np.nan), np.full((N, m), np.nan)
    if not st.any():
        return vu, ve
    vu[st], ve[st] = 0.0, 0.0
    for k, ch in enumerate((loops.noise, loops.excitation)):
        if ch is None:
            continue
        Ac, Bc, Cc, Dc = ch.subset(st).at(K)
        Y = Cc @ _gramians(Ac, Bc) @ np.swapaxes(Cc, -1, -2) + Dc @ np.swapaxes(Dc, -1, -2)
        y = np.diagonal(Y, axis1=-2, axis2=-1)
        if k == 0:
            vu[st], ve[st] = y[:, :m], ve[st] + y[:, m:]
        else:
            ve[st] = ve[st] + y
    return vu, ve


def gain_point(st: _Setting, K: np.ndarray) -> dict:
    """Worst-case (over the vertices) noise-induced u RMS and e RMS (excitation and noise),
    largest channel, and stability at the vertices and check samples, for one gain."""
    K = np.asarray(K, float)
    ok, ac, rs = st.accept(K)
    stable = bool(np.all(rs < 1) and (not st.cont_check or np.all(ac < 0)))
    L = st.loops((1.0, 1.0)).subset(np.arange(st.nV))
    vu, ve = channel_variances(L, K)
    fin = np.isfinite(vu[:, 0])
    return {
        "k_e": K,
        "stable": stable,
        "accepted": ok,
        "n_unstable_vertices": int(np.sum(~fin)),
        "u_noise_rms_worst": float(np.sqrt(np.nanmax(vu))) if fin.any() else float("nan"),
        "e_rms_worst": float(np.sqrt(np.nanmax(ve))) if fin.any() else float("nan"),
        "worst_over": "vertices" if fin.all() else "stable vertices",
    }


def pareto_front(
    inp: AnalysisInputs,
    spec: SynthesisSpec,
    n: int,
    box_info: dict | None = None,
    h2: H2Spec | None = None,
    progress=None,
    balance_gain: np.ndarray | None = None,
) -> dict:
    """``n`` certified H2 gains from noise first to accuracy first: the weight ratio
    w_e / w_u runs geometrically over 1e-2 .. 1e2 times the ratio that balances the two terms
    at ``balance_gain`` (e.g. the gain of the config's weights; default: the start gain);
    each point starts from the previous one. (Balanced at k_e = 0, the start of case 3,
    where u carries the force noise only, the front stayed near k_e = 0, far from the
    config's weights.)"""
    if n < 2:
        raise ValueError("a Pareto front needs at least 2 points")
    h2 = h2 or H2Spec()
    st = setting(inp, spec)
    K0, info0 = start_gain(st)
    if K0 is None:
        return {"success": False, "points": [], "start": info0}
    Lu = st.loops((1.0, 0.0)).subset(np.arange(st.nV))
    Le = st.loops((0.0, 1.0)).subset(np.arange(st.nV))
    Kb = K0 if balance_gain is None else np.asarray(balance_gain, float)
    ju, je = float(h2_costs(Lu, Kb).max()), float(h2_costs(Le, Kb).max())
    if not (np.isfinite(ju) and np.isfinite(je)):  # an unstable balance gain: the start's
        ju, je = float(h2_costs(Lu, K0).max()), float(h2_costs(Le, K0).max())
    bal = ju / je if je > 0 else 1.0
    ratios = bal * np.geomspace(1e-2, 1e2, n)
    points, K = [], K0
    for i, r in enumerate(ratios):
        hs = H2Spec(**{**h2.__dict__, "noise_weight": 1.0, "accuracy_weight": float(r)})
        res = synthesise_h2(inp, spec, box_info, hs, K, st)
        if res.success:
            K = res.k_e
        points.append(res)
        if progress is not None:
            progress(i + 1, n)
    return {"success": all(p.success for p in points), "points": points, "start": info0,
            "ratios": ratios, "setting": st}  # fmt: skip


def error_filter_loops(st: _Setting, pole: float) -> _Setting:
    """A low-order dynamic error compensator: a first-order low-pass in the error path,
    ``x_f+ = a x_f + (1 - a) e_meas``, ``v = k_e x_f`` with ``a = exp(-pole dt)``, so that
    the static gain acts on the filtered error. The loop stays affine in k_e (one more state
    per channel) and the same synthesis applies; only the sampled loop is checked."""
    lp = st.loop
    a = float(np.exp(-pole * st.affC.dt))
    N, n, m = lp.A0.shape[0], lp.n, lp.Lb.shape[-1]
    nw, p = lp.B0.shape[-1], lp.C0.shape[-2]
    eye = np.broadcast_to(np.eye(m), (N, m, m))
    A0 = np.concatenate([np.concatenate([lp.A0, np.zeros((N, n, m))], -1),
                         np.concatenate([(1 - a) * lp.Rc, a * eye], -1)], -2)  # fmt: skip
    B0 = np.concatenate([lp.B0, (1 - a) * lp.Re], -2)
    C0 = np.concatenate([lp.C0, np.zeros((N, p, m))], -1)
    Lb = np.concatenate([lp.Lb, np.zeros((N, m, m))], -2)
    Rc = np.concatenate([np.zeros((N, m, n)), eye], -1)
    Re = np.zeros((N, m, nw))
    f = FactoredLoop(A0, B0, C0, lp.D0, Lb, lp.Ld, Rc, Re)
    return _Setting(st.inp, st.spec, st.affC, st.nV, f, cont_check=False)


def synthesise_compensator(
    inp: AnalysisInputs,
    spec: SynthesisSpec,
    pole: float,
    K0: np.ndarray | None = None,
    box_info: dict | None = None,
    h2: H2Spec | None = None,
    st: _Setting | None = None,
    mc_samples: int | None = None,
) -> dict:
    """The H2 synthesis of the gain behind the low-pass error compensator of
    :func:`error_filter_loops` (started from ``K0``, e.g. the static H2 gain), its
    worst-vertex point and a Monte Carlo check at the seeded interior plants of the
    analysis (spectral radius of the sampled loop, the same cost channels)."""
    st = st or setting(inp, spec)
    stf = error_filter_loops(st, pole)
    res = synthesise_h2(inp, spec, box_info, h2, K0, stf)
    out: dict[str, Any] = {
        "kind": "first-order low-pass in the error path, then the static gain",
        "pole": float(pole),
        "filter_coefficient": float(np.exp(-pole * st.affC.dt)),
        "success": res.success,
        "k_e": res.k_e,
        "bound": res.bound,
        "worst_cost": res.worst_cost,
        "weights": list(res.weights),
        "iterations": len(res.iterations) - 1,
        "time_s": res.time_s,
        "certificate": None if res.certificate is None else res.certificate.summary(),
        "point": res.point,
        "diagnosis": res.diagnosis,
    }
    n = inp.samples if mc_samples is None else mc_samples
    if res.success and res.k_e is not None and n:
        C = inp.box.sample_coords(n, inp.seed)
        aff = affine_loops(inp.family, inp.box.params(C))
        mc = _Setting(inp, spec, aff, C.shape[0], factor_loop(aff.sampled, aff.m),
                      cont_check=False)  # fmt: skip
        mcf = error_filter_loops(mc, pole)
        vu, ve = channel_variances(mcf.loops((1.0, 1.0)), res.k_e)
        fin = np.isfinite(vu[:, 0])
        out["monte_carlo"] = {
            "n": int(C.shape[0]),
            "stable_fraction": float(np.mean(fin)),
            "u_noise_rms_worst": float(np.sqrt(np.nanmax(vu))) if fin.any() else None,
            "e_rms_worst": float(np.sqrt(np.nanmax(ve))) if fin.any() else None,
        }
    out["setting"] = stf
    return out
