"""Robust error feedback k_e of a DSS loop: worst-case analysis over a box of physical
parameters, LMI synthesis with certificates, and Monte Carlo validation.

The loop is any DSS loop described by a :class:`DSSLoopFamily`: for a gain ``k_e`` and a batch
of plant parameter vectors it returns the continuous loop and the loop as the rig runs it
(sampled, with computation delay). :class:`RigLoopFamily` is the ACTLab rig of paper
section 3. All loop matrices are affine in ``k_e`` (``A(k_e) = A_0 + B_k k_e C_k``, the control
law of eq. 9 with the error term replaced by ``k_e e``); :class:`AffineLoops` stores that
decomposition so that many gains are evaluated at the cost of eigenvalue computations.

Synthesis (see docs/robust.md for what is and is not guaranteed):

1. Convex step, error dynamics of eq. (8) with the feedforward of eq. (9) cancelling the known
   terms: ``e' = A_N11 e + M(theta) v``, ``v = k_e e``, with ``M(theta) = B_Ni D_Pi(theta) -
   B_Pu(theta)`` evaluated with the true plant. ``M`` is multi-affine in the box coordinates, so
   its vertex values span a polytope that contains it. A common Lyapunov matrix ``X`` and
   ``Y = k_e X`` give LMIs (Chilali-Gahinet regions): decay rate ``alpha``, a disk that keeps the
   error poles inside what the sample rate and delay allow, a damping sector; the gain, which
   multiplies the displacement noise into ``u``, is minimised.
2. Full-loop acceptance: the resulting ``k_e`` is accepted only if the whole loop (Sigma_N,
   plant, parallel design model, hold and delay) is stable with the required decay at every
   vertex and at seeded interior plants; the vertex certificate is a Lyapunov matrix per vertex
   (continuous and sampled), checked in numpy.
3. Outer search over ``alpha``: the trade-off ``J = w_n u_noise^2 + w_a e^2`` (worst vertex,
   exact discrete Lyapunov RMS) is minimised over accepted decay rates; each candidate is a
   certified convex solution. Infeasible specifications return a diagnosis.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.linalg

from rpb_opt.analysis.excitation import excitation_filter, white_noise
from rpb_opt.analysis.sync import rms_error_pct
from rpb_opt.analysis.timesim import simulate_discrete
from rpb_opt.analysis.variance import series_input
from rpb_opt.controllers.dss import (
    LoopParts,
    assemble_loop,
    closed_loop,
    discretise_numerical,
    discretise_physical,
)
from rpb_opt.controllers.family import (  # noqa: F401  (re-exported)
    DSSLoopFamily,
    LoopFamily,
    SubstructureLoopFamily,
    broadcast,
)
from rpb_opt.families.rig import RigLoopFamily  # noqa: F401  (re-exported)
from rpb_opt.linalg import dlyap_doubling_batch, eigvals_batch
from rpb_opt.models.rig import PARAM_NAMES, param_vector
from rpb_opt.models.statespace import StateSpace
from rpb_opt.synthesis.certificate import (
    ACCEPTED_STATUS,
    Certificate,
    LMICheck,
    check_definite,
    combine,
)
from rpb_opt.synthesis.lmi import PolytopicStateFeedback, Region, bisect
from rpb_opt.synthesis.uncertainty import (
    UncertainParameter,
    UncertaintyBox,
    detect_coordinates,
    multiaffine_error,
)

# ---------------------------------------------------------------------------------------
# Loop families
# ---------------------------------------------------------------------------------------


# The loop families live in rpb_opt.controllers.family (the spine) and rpb_opt.families.
_bcast_num = _bcast_phys = broadcast


# ---------------------------------------------------------------------------------------
# Affine dependence on k_e
# ---------------------------------------------------------------------------------------


@dataclass
class AffineSystem:
    """Batched state space whose matrices are affine in the m x m gain:
    X(K) = X0 + sum_ij K_ij dX[i*m + j]. Large loops are kept factored instead (``dA``,
    ``dB``, ``dC``, ``dD`` None): ``A(K) = A0 + B_k K C_k`` (:func:`affine_factors`),
    ``B(K) = B0 + B_k K R_e``, ``C(K) = C0 + L_d K C_k``, ``D(K) = D0 + L_d K R_e`` (the
    factors of :func:`rpb_opt.synthesis.h2.factor_loop`), which hold (N, n, m)-sized
    arrays where the m^2 terms hold m^2 full matrices per plant."""

    A0: np.ndarray
    B0: np.ndarray
    C0: np.ndarray
    D0: np.ndarray
    dA: np.ndarray | None
    dB: np.ndarray | None
    dC: np.ndarray | None
    dD: np.ndarray | None
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    dt: float | None
    Bk: np.ndarray | None = None
    Ck: np.ndarray | None = None
    Re: np.ndarray | None = None
    Ld: np.ndarray | None = None

    def _comb(self, X0: np.ndarray, dX: np.ndarray, K: np.ndarray) -> np.ndarray:
        k = np.asarray(K, float).ravel()
        return X0 + np.tensordot(k, dX, axes=(0, 0))

    def A(self, K: np.ndarray) -> np.ndarray:
        if self.dA is None:
            return self.A0 + self.Bk @ np.asarray(K, float) @ self.Ck
        return self._comb(self.A0, self.dA, K)

    def at(self, K: np.ndarray) -> StateSpace:
        if self.dA is None:
            K = np.asarray(K, float)
            BK, LK = self.Bk @ K, self.Ld @ K
            B, C, D = self.B0 + BK @ self.Re, self.C0 + LK @ self.Ck, self.D0 + LK @ self.Re
        else:
            B, C = self._comb(self.B0, self.dB, K), self._comb(self.C0, self.dC, K)
            D = self._comb(self.D0, self.dD, K)
        return StateSpace(self.A(K), B, C, D, self.inputs, self.outputs, self.dt)

    def subset(self, idx: np.ndarray) -> AffineSystem:
        sub = lambda X: None if X is None else X[idx]  # noqa: E731
        term = lambda X: None if X is None else X[:, idx]  # noqa: E731
        return AffineSystem(
            self.A0[idx], self.B0[idx], self.C0[idx], self.D0[idx],
            term(self.dA), term(self.dB), term(self.dC), term(self.dD), self.inputs,
            self.outputs, self.dt, sub(self.Bk), sub(self.Ck), sub(self.Re), sub(self.Ld),
        )  # fmt: skip


#: Above this many bytes of the m^2 state-matrix terms, :class:`AffineSystem` keeps the state
#: matrix factored (the RPB's 6 lines: 36 terms of 116 loops of ~100 states, 330 MB; the
#: rig's loops stay dense, 6 MB).
DENSE_AFFINE_BYTES = 32 * 2**20


class _AffineBuilder:
    """The affine system of the loops at K = 0 and at the m^2 unit gains E_ij, added in that
    order. With ``m`` and more than :data:`DENSE_AFFINE_BYTES` of state-matrix terms the
    system is factored on the way and the terms are not kept: the same B_k as
    :func:`affine_factors` and R_e, L_d as :func:`rpb_opt.synthesis.h2.factor_loop` compute
    from them, summed in the same order (B_k's column i is complete after the m terms of
    row i, whose input terms wait until then)."""

    def __init__(self, m: int | None = None) -> None:
        self.m, self.s0, self.k = m, None, 0
        self.d: dict[str, list] = {f: [] for f in "ABCD"}

    def add(self, s: StateSpace) -> None:
        if self.s0 is None:
            self.s0 = s
            m = self.m
            self.factored = m is not None and m * m * s.A.size * 8 > DENSE_AFFINE_BYTES
            if self.factored:
                N, n = s.A.shape[0], s.A.shape[-1]
                self.Ck = s.C[..., [s.outputs.index(f"e[{i}]") for i in range(m)], :]
                self.Bk = np.zeros((N, n, m))
                self.Re = np.zeros((N, m, s.B.shape[-1]))
                self.Ld = np.zeros((N, s.C.shape[-2], m))
                self.row: list[np.ndarray] = []  # input terms of the current row i
            return
        s0 = self.s0
        if not self.factored:
            for f in "ABCD":
                self.d[f].append(getattr(s, f) - getattr(s0, f))
            self.k += 1
            return
        m = self.m
        i, j = divmod(self.k, m)
        c = self.Ck[:, j, :]
        cc = np.sum(c * c, -1)[:, None]
        self.Bk[:, :, i] += np.einsum("nab,nb->na", s.A - s0.A, c) / cc
        self.Ld[:, :, i] += np.einsum("npa,na->np", s.C - s0.C, c) / cc
        self.row.append(s.B - s0.B)
        if j == m - 1:  # B_k's column i is complete: the input terms of row i
            li = self.Bk[:, :, i] / m
            ll = np.sum(li * li, -1)[:, None]
            for jj, dB in enumerate(self.row):
                self.Re[:, jj, :] += np.einsum("na,naw->nw", li, dB) / ll
            self.row = []
        self.k += 1

    def done(self) -> AffineSystem:
        s0 = self.s0
        if self.factored:
            m = self.m
            return AffineSystem(s0.A, s0.B, s0.C, s0.D, None, None, None, None, s0.inputs,
                                s0.outputs, s0.dt, self.Bk / m, self.Ck, self.Re / m,
                                self.Ld / m)  # fmt: skip
        st = lambda f: np.stack(self.d[f])  # noqa: E731
        return AffineSystem(s0.A, s0.B, s0.C, s0.D, st("A"), st("B"), st("C"), st("D"),
                            s0.inputs, s0.outputs, s0.dt)  # fmt: skip


def _affine(systems, m: int | None = None) -> AffineSystem:
    b = _AffineBuilder(m)
    for s in systems:
        b.add(s)
    return b.done()


@dataclass
class AffineLoops:
    """Continuous and sampled loops of a batch of plants as affine functions of k_e."""

    params: np.ndarray
    m: int
    dt: float
    continuous: AffineSystem
    sampled: AffineSystem

    def margins(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Largest real part of the continuous loop and spectral radius of the sampled loop."""
        ac = eigvals_batch(self.continuous.A(K)).real.max(axis=-1)
        rs = np.abs(eigvals_batch(self.sampled.A(K))).max(axis=-1)
        return ac, rs

    def subset(self, idx: np.ndarray) -> AffineLoops:
        return AffineLoops(
            self.params[idx], self.m, self.dt, self.continuous.subset(idx), self.sampled.subset(idx)
        )


def affine_loops(family: DSSLoopFamily, P: np.ndarray) -> AffineLoops:
    """Evaluate the loops at k_e = 0 and at the m^2 unit matrices E_ij: the loop matrices are
    affine in k_e (u = k_e e_meas + feedforward), so these 1 + m^2 evaluations determine them
    for every gain (checked in the tests against direct evaluation)."""
    m = family.m
    P = np.atleast_2d(P)
    plant = family._plant(P) if hasattr(family, "_plant") else None
    kw = {"plant": plant} if plant is not None else {}
    conts, samps = _AffineBuilder(m), _AffineBuilder(m)  # the loops are not all kept
    parts = _sampled_parts(family, plant)
    for k in range(m * m + 1):
        K = np.zeros((m, m))
        if k:
            K.flat[k - 1] = 1.0
        if parts is None:
            c, s = family.loops(K, P, **kw)
        else:  # LoopFamily.loops with the zero-order holds, which do not depend on K, once
            ctrl = family.controller(K)
            c = closed_loop(parts.num, parts.model, ctrl, parts.plant, family.feedforward_states)
            s = assemble_loop(parts.sampled, ctrl, family.feedforward_states, family.delay,
                              family.dt, False)  # fmt: skip
        conts.add(c)
        samps.add(s)
    return AffineLoops(P, m, family.dt, conts.done(), samps.done())


@dataclass
class _Parts:
    num: Any
    model: Any
    plant: Any
    sampled: LoopParts


def _sampled_parts(family, plant) -> _Parts | None:
    """The parts of :meth:`LoopFamily.loops` that do not depend on the gain (design
    substructures and the plant, and their zero-order holds), for a family that uses that
    method unchanged; None otherwise."""
    if plant is None or getattr(type(family), "loops", None) is not LoopFamily.loops:
        return None
    N = plant.A.shape[0]
    num, model = broadcast(family.numerical, N), broadcast(family.physical, N)
    dt = family.dt
    sampled = LoopParts(discretise_numerical(num, dt), discretise_physical(plant, dt),
                        discretise_physical(model, dt))  # fmt: skip
    return _Parts(num, model, plant, sampled)


def affine_factors(aff: AffineSystem, m: int) -> tuple[np.ndarray, np.ndarray]:
    """B_k (N, n, m) and C_k (N, m, n) with A(K) = A0 + B_k K C_k. C_k are the rows of the
    loop output ``e`` (= z_N - z_P, the error the gain multiplies)."""
    if aff.dA is None:  # kept factored
        return aff.Bk, aff.Ck
    Ck = aff.C0[..., [aff.outputs.index(f"e[{i}]") for i in range(m)], :]
    N, n = aff.A0.shape[0], aff.A0.shape[-1]
    Bk = np.zeros((N, n, m))
    for i in range(m):
        for j in range(m):
            c = Ck[:, j, :]
            Bk[:, :, i] += (
                np.einsum("nab,nb->na", aff.dA[i * m + j], c) / np.sum(c * c, -1)[:, None]
            )
    return Bk / m, Ck


# ---------------------------------------------------------------------------------------
# Noise and accuracy from Lyapunov equations
# ---------------------------------------------------------------------------------------


def noise_variances(sys: StateSpace, displacement_std: float, force_std: float) -> np.ndarray:
    """Input variances per sample: 0 for r', sigma_z^2 for n_z[*], sigma_F^2 for n_F[*]."""
    var = np.zeros(len(sys.inputs))
    for k, name in enumerate(sys.inputs):
        if name.startswith("n_z"):
            var[k] = displacement_std**2
        elif name.startswith("n_F"):
            var[k] = force_std**2
    return var


def _output_rms(sys: StateSpace, input_var: np.ndarray) -> np.ndarray:
    """:func:`rpb_opt.analysis.variance.output_rms` of a sampled system (the same
    operations), with the batch of Lyapunov equations spread over the cores."""
    W = np.diag(np.asarray(input_var, dtype=float))
    Q = sys.B @ W @ np.swapaxes(sys.B, -1, -2)
    X = dlyap_doubling_batch(sys.A, Q)
    Y = sys.C @ X @ np.swapaxes(sys.C, -1, -2) + sys.D @ W @ np.swapaxes(sys.D, -1, -2)
    return np.sqrt(np.clip(np.diagonal(Y, axis1=-2, axis2=-1), 0.0, None))


def loop_rms(
    samp: StateSpace,
    noise: tuple[float, float],
    excitation: StateSpace | None,
    stable: np.ndarray,
) -> dict[str, np.ndarray]:
    """Noise-induced RMS of u and e (sampled loop, exact discrete Lyapunov equation) and the
    excitation-induced RMS of e (with the excitation filter in series); NaN where unstable."""
    N = samp.A.shape[0]
    iu, ie = samp.output_index("u"), samp.output_index("e")
    m = len(iu)
    out = {k: np.full((N, m), np.nan) for k in ("u_noise", "e_noise", "e_excitation")}
    idx = np.where(stable)[0]
    if idx.size == 0:
        return out
    sub = StateSpace(samp.A[idx], samp.B[idx], samp.C[idx], samp.D[idx],
                     samp.inputs, samp.outputs, samp.dt)  # fmt: skip
    var = noise_variances(sub, *noise)
    if np.any(var > 0):
        r = _output_rms(sub, var)
        out["u_noise"][idx], out["e_noise"][idx] = r[:, iu], r[:, ie]
    else:
        out["u_noise"][idx] = 0.0
        out["e_noise"][idx] = 0.0
    if excitation is not None:
        aug = series_input(excitation, sub, list(excitation.outputs))
        v = np.zeros(len(aug.inputs))
        v[aug.input_index("w")[0]] = 1.0
        r = _output_rms(aug, v)
        out["e_excitation"][idx] = r[:, ie]
    return out


# ---------------------------------------------------------------------------------------
# Worst-case analysis
# ---------------------------------------------------------------------------------------


def sampled_rate(rho: np.ndarray, dt: float) -> np.ndarray:
    """Equivalent continuous decay ln(rho)/dt (1/s; > 0 unstable) of a spectral radius."""
    with np.errstate(divide="ignore"):
        return np.log(np.asarray(rho, float)) / dt


@dataclass
class Scan:
    """Margins at a batch of plants: continuous max real part and sampled spectral radius."""

    coords: np.ndarray
    max_real: np.ndarray
    spectral_radius: np.ndarray
    dt: float

    @property
    def rate(self) -> np.ndarray:
        return sampled_rate(self.spectral_radius, self.dt)

    @property
    def stable(self) -> np.ndarray:
        return (self.max_real < 0) & (self.spectral_radius < 1)


def _worst(box: UncertaintyBox, sc: Scan) -> dict:
    ic, isamp = int(np.argmax(sc.max_real)), int(np.argmax(sc.spectral_radius))
    return {
        "n": int(sc.max_real.size),
        "max_real_worst": float(sc.max_real[ic]),
        "spectral_radius_worst": float(sc.spectral_radius[isamp]),
        "sampled_rate_worst": float(sc.rate[isamp]),
        "stable_fraction_continuous": float(np.mean(sc.max_real < 0)),
        "stable_fraction_sampled": float(np.mean(sc.spectral_radius < 1)),
        "worst_continuous_at": box.describe(sc.coords[ic : ic + 1]),
        "worst_sampled_at": box.describe(sc.coords[isamp : isamp + 1]),
    }


def _scan_points(family, K, box: UncertaintyBox, coords: np.ndarray) -> Scan:
    cont, samp = family.loops(K, box.params(coords))
    ac = eigvals_batch(cont.A).real.max(axis=-1)
    rs = np.abs(eigvals_batch(samp.A)).max(axis=-1)
    return Scan(coords, ac, rs, family.dt)


def parameter_boundaries(
    family, K, box: UncertaintyBox, s_max: float = 4.0, grid: int = 17, refine: int = 10
) -> dict[str, dict[str, float | None]]:
    """Where the loop loses stability when one parameter moves away from its nominal (others
    nominal): the relative deviation (value/nominal - 1) on each side at which the continuous
    or sampled loop becomes unstable, searched up to s_max times the configured range; None if
    it stays stable. The loop at nominal must be stable for a boundary to mean anything."""
    s = np.linspace(0.0, s_max, grid)
    res: dict[str, dict[str, float | None]] = {}
    rows, meta = [], []
    for j, par in enumerate(box.parameters):
        for side, bound in (("low", par.low), ("high", par.high)):
            vals = par.nominal + s * (bound - par.nominal)
            ok = vals > 0.02 * par.nominal
            for k in np.where(ok)[0]:
                meta.append((j, side, k))
                rows.append(vals[k])
    vals = np.array(rows)
    P = np.tile(box.nominal_params(), (len(vals), 1))
    for r, (j, _side, _k) in enumerate(meta):
        P[r] = _with_value(box, j, vals[r])
    cont, samp = family.loops(K, P)
    unstable = (eigvals_batch(cont.A).real.max(-1) >= 0) | (
        np.abs(eigvals_batch(samp.A)).max(-1) >= 1
    )
    for par in box.parameters:
        res[par.name] = {"low": None, "high": None}
    brackets = []
    for j, par in enumerate(box.parameters):
        for side in ("low", "high"):
            ks = [(r, k) for r, (jj, sd, k) in enumerate(meta) if jj == j and sd == side]
            prev_v = par.nominal
            for r, _k in ks:
                if unstable[r]:
                    brackets.append((j, side, prev_v, vals[r]))
                    break
                prev_v = vals[r]
    # refine all brackets together (batched bisection)
    for _ in range(refine):
        if not brackets:
            break
        mids = np.array([0.5 * (a + b) for (_, _, a, b) in brackets])
        P = np.stack(
            [_with_value(box, j, v) for (j, _, _, _), v in zip(brackets, mids, strict=True)]
        )
        cont, samp = family.loops(K, P)
        un = (eigvals_batch(cont.A).real.max(-1) >= 0) | (
            np.abs(eigvals_batch(samp.A)).max(-1) >= 1
        )
        brackets = [
            (j, sd, a, m) if u else (j, sd, m, b)
            for (j, sd, a, b), m, u in zip(brackets, mids, un, strict=True)
        ]
    for j, side, a, b in brackets:
        par = box.parameters[j]
        res[par.name][side] = float(0.5 * (a + b) / par.nominal - 1.0)
    return res


def _with_value(box: UncertaintyBox, j: int, v: float) -> np.ndarray:
    """Nominal parameter vector with uncertain parameter j at value v (also outside the box)."""
    par = box.parameters[j]
    lo, hi = min(par.low, v), max(par.high, v)

    wide = replace(par, low=lo, high=hi) if (lo < par.low or hi > par.high) else par
    b2 = replace(box, parameters=tuple(wide if i == j else q for i, q in enumerate(box.parameters)))
    t = b2.nominal_coords()
    t[j] = float(wide.coord(v))
    return b2.params(t[None])[0]


def box_scale_limit(box: UncertaintyBox, s_hi: float = 4.0) -> float:
    """Upper end of the box-scale searches: s_hi, capped so that every positive parameter's
    low bound stays at or above 2 % of its nominal (:meth:`UncertaintyBox.max_scale`)."""
    return float(min(s_hi, box.max_scale()))


def largest_stable_box(
    family, K, box: UncertaintyBox, s_hi: float = 4.0, rtol: float = 0.01, decay: float = 0.0
) -> float:
    """Largest scale s in [0, min(s_hi, cap)] (bisection) for which the loop is stable with
    decay ``decay`` (continuous and sampled) at every vertex of ``box.scaled(s)``; 0 if the
    nominal itself fails. The cap :func:`box_scale_limit` keeps every positive parameter
    positive; a result equal to it means "stable up to the cap"."""
    s_hi = box_scale_limit(box, s_hi)
    V = box.vertex_coords()
    rho_max = np.exp(-decay * family.dt)

    def ok(s: float) -> bool:
        b = box.scaled(s)
        cont, samp = family.loops(K, b.params(V))
        return bool(
            np.all(eigvals_batch(cont.A).real.max(-1) < -decay)
            and np.all(np.abs(eigvals_batch(samp.A)).max(-1) < rho_max)
        )

    if not ok(1e-9):
        return 0.0
    if ok(s_hi):
        return float(s_hi)
    return float(bisect(ok, 1e-9, s_hi, rtol))


def attribution(box: UncertaintyBox, sc: Scan, margin: np.ndarray) -> dict[str, Any]:
    """Which parameters drive the margin: least-squares fit of the margin (1/s, > 0 unstable)
    over the box coordinates centred to [-1, 1]; coefficient = change of the margin from the
    middle to the upper end of a parameter's range. Ranked by |coefficient|."""
    ok = np.isfinite(margin)
    X = 2.0 * sc.coords[ok] - 1.0
    y = margin[ok]
    if y.size <= box.dim + 1:
        return {"ranking": [], "coefficients": {}, "r2": float("nan")}
    A = np.hstack([np.ones((y.size, 1)), X])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    pred = A @ coef
    ss = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum((y - pred) ** 2)) / ss if ss > 0 else 1.0
    c = {p.name: float(coef[j + 1]) for j, p in enumerate(box.parameters)}
    rank = sorted(c, key=lambda k: -abs(c[k]))
    return {"ranking": rank, "coefficients": c, "r2": r2}


def worst_vertex_sensitivity(
    family, K, box: UncertaintyBox, coords: np.ndarray
) -> dict[str, float]:
    """At a worst plant: improvement of the sampled-loop rate (1/s) when each parameter alone
    is put back to its nominal value (a large value = that parameter drives the worst case)."""
    t0 = box.nominal_coords()
    C = np.tile(coords, (box.dim + 1, 1))
    for j in range(box.dim):
        C[j + 1, j] = t0[j]
    sc = _scan_points(family, K, box, C)
    r = sc.rate
    return {p.name: float(r[0] - r[j + 1]) for j, p in enumerate(box.parameters)}


@dataclass
class AnalysisInputs:
    """Everything an analysis or synthesis needs besides the gain."""

    family: Any
    box: UncertaintyBox
    noise: tuple[float, float]  # displacement std (m), force std (N)
    excitation: StateSpace | None
    samples: int = 1000
    seed: int = 0


def analyse_gain(
    inp: AnalysisInputs,
    K: np.ndarray,
    name: str = "k_e",
    detail: bool = True,
    keep: dict | None = None,
    rms: str = "all",
) -> dict:
    """Worst case of one gain over the box: every vertex and ``samples`` seeded interior
    plants; where the loop loses stability (per-parameter boundaries, worst plants, largest
    stable box) and which parameters drive it; noise-induced RMS of u and e. ``keep``
    (a dict) receives the interior plants' scan, which are the Monte Carlo plants of
    :func:`monte_carlo` (same seed): passed there, they are not evaluated twice.
    ``rms="nominal"``: the RMS values at the nominal plant only (the Lyapunov equations of
    the other plants are not solved; their RMS entries are NaN and the worst-case RMS None)."""
    if rms not in ("all", "nominal"):
        raise ValueError(f"rms must be 'all' or 'nominal', got {rms!r}")
    fam, box = inp.family, inp.box
    t0 = time.perf_counter()
    K = np.asarray(K, float)
    V = box.vertex_coords()
    S = box.sample_coords(inp.samples, inp.seed)
    nom = box.nominal_coords()[None]
    coords = np.vstack([nom, V, S])
    cont, samp = fam.loops(K, box.params(coords))
    sc = Scan(coords, eigvals_batch(cont.A).real.max(-1),
              np.abs(eigvals_batch(samp.A)).max(-1), fam.dt)  # fmt: skip
    nV = V.shape[0]
    iv, is_ = slice(1, 1 + nV), slice(1 + nV, None)
    sub = lambda s, sl: Scan(s.coords[sl], s.max_real[sl], s.spectral_radius[sl], s.dt)  # noqa: E731
    sv, ss = sub(sc, iv), sub(sc, is_)
    where = sc.stable if rms == "all" else sc.stable & (np.arange(sc.stable.size) == 0)
    rms = loop_rms(samp, inp.noise, inp.excitation, where)
    if keep is not None:
        keep.update(k_e=K.copy(), coords=S, max_real=sc.max_real[is_],
                    spectral_radius=sc.spectral_radius[is_],
                    rms={k: v[is_] for k, v in rms.items()})  # fmt: skip
    out: dict[str, Any] = {
        "name": name,
        "k_e": K,
        "k_e_frobenius": float(np.linalg.norm(K)),
        "nominal": {
            "max_real": float(sc.max_real[0]),
            "spectral_radius": float(sc.spectral_radius[0]),
            "sampled_rate": float(sc.rate[0]),
            "u_noise_rms": rms["u_noise"][0],
            "e_noise_rms": rms["e_noise"][0],
            "e_excitation_rms": rms["e_excitation"][0],
        },
        "vertices": _worst(box, sv),
        "samples": _worst(box, ss) if ss.max_real.size else None,
    }
    allv = sub(sc, slice(1, None))
    w = _worst(box, allv)
    out["worst_case"] = {
        "max_real": w["max_real_worst"],
        "spectral_radius": w["spectral_radius_worst"],
        "sampled_rate": w["sampled_rate_worst"],
        "stable": bool(np.all(allv.stable)),
        "stable_fraction": float(np.mean(allv.stable)),
        "worst_sampled_at": w["worst_sampled_at"],
    }
    st = sc.stable[1:]

    def worst(x: np.ndarray) -> np.ndarray | None:
        y = x[1:][st]
        return np.max(y, axis=0) if st.any() and np.all(np.isfinite(y)) else None

    out["noise_rms_worst_stable"] = {
        "u": worst(rms["u_noise"]),
        "e": worst(rms["e_noise"]),
        "e_excitation": worst(rms["e_excitation"]),
    }
    if detail:
        out["boundaries"] = parameter_boundaries(fam, K, box)
        out["largest_stable_box"] = largest_stable_box(fam, K, box)
        out["largest_stable_box_limit"] = box_scale_limit(box)
        margin = np.maximum(allv.max_real, allv.rate)
        out["drivers"] = attribution(box, allv, margin)
        iw = int(np.argmax(allv.spectral_radius))
        out["worst_plant_sensitivity"] = worst_vertex_sensitivity(
            fam, K, box, allv.coords[iw : iw + 1]
        )
    out["time_s"] = time.perf_counter() - t0
    return out


# ---------------------------------------------------------------------------------------
# Box construction for a family
# ---------------------------------------------------------------------------------------


def prepare_box(
    family, box: UncertaintyBox, fixed: dict | None = None
) -> tuple[UncertaintyBox, dict]:
    """Choose each parameter's coordinate so that the error model M(theta) and the continuous
    loop are affine along it (linear or inverse) and report how multi-affine they are: a
    multi-affine error below ~1e-9 means the vertex polytope contains the box."""
    K0 = family.pole_placement_gain()
    f_loop = lambda P: family.loops(K0, P, sampled=False)[0].A  # noqa: E731
    f_M = lambda P: family.error_model(P)[1]  # noqa: E731
    b, errs = detect_coordinates(box, f_loop, fixed=fixed)
    info = {
        "coordinates": {p.name: p.coordinate for p in b.parameters},
        "axis_nonaffinity": errs,
        "multiaffine_error_loop": multiaffine_error(b, f_loop),
        "multiaffine_error_M": multiaffine_error(b, f_M),
    }
    return b, info


# ---------------------------------------------------------------------------------------
# Synthesis
# ---------------------------------------------------------------------------------------


@dataclass
class SynthesisSpec:
    decay_rate: float = 50.0
    disk_radius: float = 2618.0
    disk_center: float = 0.0
    sector_deg: float | None = 60.0
    solver: str = "clarabel"
    noise_weight: float = 1.0
    accuracy_weight: float = 1.0
    full_loop_decay: float = 0.5
    max_decay_rate: float | None = None
    check_samples: int = 200
    grid_points: int = 10
    bisection_steps: int = 6
    seed: int = 0

    def regions(self) -> list[Region]:
        r = [Region.disk(self.disk_radius, self.disk_center)]
        if self.sector_deg is not None:
            r.append(Region.sector(self.sector_deg))
        return r

    @property
    def alpha_top(self) -> float:
        # poles in the disk |z - c| < r reach Re z = c - r at most: decay rates below r - c
        top = self.disk_radius - self.disk_center
        if self.max_decay_rate is not None:
            top = min(top, self.max_decay_rate)
        return 0.98 * top


@dataclass
class Candidate:
    """One decay rate tried by the search."""

    alpha: float
    lmi_ok: bool
    K: np.ndarray | None = None
    gain_bound: float = float("nan")
    accepted: bool = False
    max_real: float = float("nan")
    spectral_radius: float = float("nan")
    objective: float = float("nan")
    u_noise: float = float("nan")
    e_total: float = float("nan")
    lmi: Any = None

    def as_dict(self) -> dict:
        return {
            "alpha": self.alpha,
            "lmi_ok": self.lmi_ok,
            "k_e": self.K,
            "gain_bound": self.gain_bound,
            "k_e_frobenius": float(np.linalg.norm(self.K)) if self.K is not None else None,
            "accepted": self.accepted,
            "max_real_worst": self.max_real,
            "spectral_radius_worst": self.spectral_radius,
            "objective": self.objective,
            "u_noise_rms_worst": self.u_noise,
            "e_rms_worst": self.e_total,
        }


@dataclass
class SynthesisResult:
    success: bool
    k_e: np.ndarray | None
    alpha: float | None
    certificate: Certificate | None
    candidates: list[Candidate]
    diagnosis: dict | None
    time_s: float
    box_info: dict = field(default_factory=dict)

    def as_dict(self, with_matrices: bool = False) -> dict:
        return {
            "success": self.success,
            "k_e": self.k_e,
            "decay_rate": self.alpha,
            "certificate": None
            if self.certificate is None
            else (
                self.certificate.as_dict(with_matrices)
                if with_matrices
                else self.certificate.summary()
            ),
            "search": [c.as_dict() for c in self.candidates],
            "diagnosis": self.diagnosis,
            "time_s": self.time_s,
            "box": self.box_info,
        }


def _unique_index(mats: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """Indices of the distinct matrices (first occurrences, in order)."""
    scale = max(float(np.max(np.abs(mats))), 1e-300)
    keys = np.round(mats / (scale * rtol)).reshape(mats.shape[0], -1)
    _, idx = np.unique(keys, axis=0, return_index=True)
    return np.sort(idx)


def error_vertices(
    family, box: UncertaintyBox, extra_samples: int = 0, seed: int = 0, with_coords: bool = False
):
    """A_N11 and the distinct vertex matrices M_v of the error dynamics (plus interior samples
    when M is not multi-affine in the box coordinates); optionally the box coordinates of each."""
    C = box.vertex_coords()
    if extra_samples:
        C = np.vstack([C, box.sample_coords(extra_samples, seed)])
    A11, M = family.error_model(box.params(C))
    idx = _unique_index(M)
    return (A11, M[idx], C[idx]) if with_coords else (A11, M[idx])


def error_lmi(family, box: UncertaintyBox, spec: SynthesisSpec, extra_samples: int = 0):
    A11, Mv = error_vertices(family, box, extra_samples, spec.seed)
    sf = PolytopicStateFeedback(
        [A11] * len(Mv),
        list(Mv),
        spec.regions(),
        solver=spec.solver,
    )
    return sf, Mv


#: Rounding-level tolerance of the full-loop certificate, per state: a residual or an
#: eigenvalue smaller than ``FLOAT_TOL * n * ||.||`` is indistinguishable from zero.
FLOAT_TOL = 100.0 * float(np.finfo(float).eps)


def full_loop_certificate(aff: AffineLoops, K: np.ndarray, decay: float) -> Certificate:
    """Vertex-wise Lyapunov certificate of the decay margin of the full loop (numpy).

    Continuous: with ``a = A + decay I`` (states balanced, time scaled), P solves
    ``a^T P + P a = -I``; the loop decays faster than ``decay`` iff ``a`` is Hurwitz iff
    ``P > 0`` and ``a^T P + P a < 0``. Sampled: with ``r = exp(-decay dt)`` and
    ``D = A_d / r``, P solves ``D^T P D - P = -I``; ``rho(A_d) < r`` iff ``P > 0`` and
    ``D^T P D - P < 0``. Both inequalities are recomputed from the solved P and must hold
    beyond rounding: ``lambda_min(P) > tol ||P||`` and
    ``-lambda_max(residual) > tol (2 ||a|| + 1) ||P||`` (``||D||^2 + 1`` sampled) with
    ``tol = n`` x :data:`FLOAT_TOL`, so that a certificate fails only where the eigenvalue
    margin is at rounding level or P does not prove it (no fixed conditioning bound on P).
    """
    t0 = time.perf_counter()
    cert = Certificate("full_loop_vertices", "lyapunov_equation", "scipy", 0.0)
    Ac = aff.continuous.A(K)
    Ad = aff.sampled.A(K)
    r = np.exp(-decay * aff.dt)
    Tc = _balance_T(Ac[0])
    Td = _balance_T(Ad[0] - np.eye(Ad.shape[-1]))
    Tci, Tdi = np.linalg.inv(Tc), np.linalg.inv(Td)
    w = float(np.max(np.abs(np.linalg.eigvals(Ac[0])))) or 1.0
    nc, nd = Ac.shape[-1], Ad.shape[-1]
    tol_c, tol_d = nc * FLOAT_TOL, nd * FLOAT_TOL

    def lyap_checks(name: str, P: np.ndarray, R: np.ndarray, scale: np.ndarray, tol: float):
        """Per vertex: P > 0 and the residual < 0 beyond rounding (the eigenvalues and norms
        batched; a vertex with a non-finite P or residual fails)."""
        N = P.shape[0]
        fin = np.all(np.isfinite(P), axis=(-2, -1)) & np.all(np.isfinite(R), axis=(-2, -1))
        evP = np.full((N, P.shape[-1]), np.nan)
        lam, nP = np.full(N, np.nan), np.full(N, np.nan)
        if fin.any():
            Pf, Rf = P[fin], R[fin]
            evP[fin] = np.linalg.eigvalsh(0.5 * (Pf + np.swapaxes(Pf, -1, -2)))
            lam[fin] = np.linalg.eigvalsh(0.5 * (Rf + np.swapaxes(Rf, -1, -2)))[:, -1]
            nP[fin] = np.linalg.norm(Pf, 2, axis=(-2, -1))
        out = []
        for v in range(N):
            if fin[v]:
                nrm = float(np.max(np.abs(evP[v])))
                out.append((LMICheck(f"P_{name}[{v}]", "pos", float(evP[v, 0]), nrm, tol),
                            LMICheck(f"lyapunov_{name}[{v}]", "neg", float(lam[v]),
                                     float(scale[v]) * float(nP[v]), tol)))  # fmt: skip
            else:
                bad = LMICheck(f"lyapunov_{name}[{v}]", "neg", float("nan"), 1.0, tol)
                out.append((check_definite(f"P_{name}[{v}]", P[v], "pos", tol), bad))
        return out

    N = Ac.shape[0]
    Pc, Rc = np.empty((N, nc, nc)), np.empty((N, nc, nc))
    Pd, Rd = np.empty((N, nd, nd)), np.empty((N, nd, nd))
    a_all, D_all = np.empty((N, nc, nc)), np.empty((N, nd, nd))
    for v in range(N):  # one Lyapunov matrix per vertex (scipy); the checks batched below
        A = Tci @ Ac[v] @ Tc / w
        a = A + (decay / w) * np.eye(nc)
        try:
            P = scipy.linalg.solve_continuous_lyapunov(a.T, -np.eye(nc))
        except (np.linalg.LinAlgError, ValueError):
            P = np.full_like(A, np.nan)
        Pc[v], Rc[v], a_all[v] = P, a.T @ P + P @ a, a
        D = Tdi @ Ad[v] @ Td / r
        try:
            X = scipy.linalg.solve_discrete_lyapunov(D.T, np.eye(nd))
        except (np.linalg.LinAlgError, ValueError):
            X = np.full_like(D, np.nan)
        Pd[v], Rd[v], D_all[v] = X, D.T @ X @ D - X, D
    # the 2-norms batched (the same singular values, LAPACK's gesdd per matrix)
    sc = 2.0 * np.linalg.norm(a_all, 2, axis=(-2, -1)) + 1.0
    sd = np.linalg.norm(D_all, 2, axis=(-2, -1)) ** 2 + 1.0
    checks_c = lyap_checks("continuous", Pc, Rc, sc, tol_c)
    checks_d = lyap_checks("sampled", Pd, Rd, sd, tol_d)
    for c, d in zip(checks_c, checks_d, strict=True):  # per vertex: continuous, sampled
        cert.checks.extend([*c, *d])
    cert.matrices.update({"P_continuous[0]": Pc[0], "P_sampled[0]": Pd[0]})
    cert.solve_time_s = time.perf_counter() - t0
    cert.notes.append(
        f"decay margin {decay:g} 1/s certified on the shifted loops (A + {decay:g} I, "
        f"A_d / {r:.10g}), one Lyapunov matrix per vertex ({Ac.shape[0]} vertices): certifies "
        "each vertex loop, not the box interior (see the interior sample scan)"
    )
    return cert


def _balance_T(A: np.ndarray) -> np.ndarray:
    _, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return np.diag(scale)


def _evaluate(inp: AnalysisInputs, spec: SynthesisSpec, affV: AffineLoops, affC: AffineLoops,
              cand: Candidate) -> Candidate:  # fmt: skip
    """Full-loop acceptance and trade-off objective of one candidate gain."""
    K = cand.K
    assert K is not None
    ac, rs = affC.margins(K)
    cand.max_real, cand.spectral_radius = float(ac.max()), float(rs.max())
    rmax = np.exp(-spec.full_loop_decay * affC.dt)
    cand.accepted = bool(cand.lmi_ok and np.all(ac < -spec.full_loop_decay) and np.all(rs < rmax))
    if cand.accepted:
        samp = affV.sampled.at(K)
        rms = loop_rms(samp, inp.noise, inp.excitation, np.ones(samp.A.shape[0], bool))
        u = float(np.nanmax(rms["u_noise"]))
        e_exc = rms["e_excitation"] if inp.excitation is not None else 0.0
        e = float(np.nanmax(np.sqrt(np.asarray(e_exc) ** 2 + rms["e_noise"] ** 2)))
        cand.u_noise, cand.e_total = u, e
        cand.objective = spec.noise_weight * u * u + spec.accuracy_weight * e * e
    return cand


def _golden_step(
    a: float, b: float, x1: float, x2: float, c1: Candidate, c2: Candidate, cands: list
) -> tuple[float, float]:
    """One golden-section update of the log-decay-rate bracket [a, b] from the probes x1 < x2.

    The bracket never narrows towards a rejected probe: with one probe rejected it keeps the
    side of the accepted one; with both rejected it keeps the part that holds the best
    accepted decay rate found so far (between the probes, or beyond one of them)."""
    f1 = c1.objective if c1.accepted else np.inf
    f2 = c2.objective if c2.accepted else np.inf
    if np.isfinite(f1) or np.isfinite(f2):
        return (a, x2) if f1 <= f2 else (x1, b)
    inside = [c for c in cands if c.accepted and a <= np.log(c.alpha) <= b]
    if not inside:
        return a, b
    best = np.log(min(inside, key=lambda c: c.objective).alpha)
    if best < x1:
        return a, x1
    if best > x2:
        return x2, b
    return x1, x2


def synthesise(
    inp: AnalysisInputs, spec: SynthesisSpec, box_info: dict | None = None
) -> SynthesisResult:
    """LMI synthesis of a robust k_e (module docstring): convex error-dynamics step per decay
    rate, full-loop acceptance at vertices and interior plants, search over the decay rate."""
    t_start = time.perf_counter()
    fam, box = inp.family, inp.box
    box_info = dict(box_info or {})
    err_M = box_info.get("multiaffine_error_M")
    exact = err_M is not None and bool(err_M <= 1e-9)
    extra = 0 if exact else max(spec.check_samples, 4 * box.dim)
    sf, Mv = error_lmi(fam, box, spec, extra)
    box_info.update({"error_model_vertices": int(len(Mv)), "error_polytope_exact": exact})
    V = box.vertex_coords()
    S = box.sample_coords(spec.check_samples, spec.seed + 1)
    affC = affine_loops(fam, box.params(np.vstack([V, S])))
    affV = affC.subset(np.arange(V.shape[0]))
    cands: list[Candidate] = []
    memo: dict[float, Candidate] = {}

    def run(alpha: float) -> Candidate:
        key = round(float(alpha), 9)
        if key in memo:
            return memo[key]
        res = sf.solve(alpha)
        c = Candidate(alpha, res.ok, res.K, res.gain_bound, lmi=res)
        if res.ok:
            c = _evaluate(inp, spec, affV, affC, c)
        cands.append(c)
        memo[key] = c
        return c

    a0 = spec.decay_rate
    first = run(a0)
    if not first.lmi_ok:
        diag = diagnose_error_lmi(fam, box, spec, first)
        return SynthesisResult(False, None, None, first.lmi.certificate, cands, diag,
                               time.perf_counter() - t_start, box_info)  # fmt: skip
    top = max(spec.alpha_top, a0 * 1.0001)
    grid = np.geomspace(a0, top, spec.grid_points)[1:] if top > a0 else np.array([])
    if not first.accepted or spec.accuracy_weight > 0:
        for a in grid:
            c = run(float(a))
            if not c.lmi_ok:
                break
            if c.accepted and spec.accuracy_weight == 0:
                break
    acc = [c for c in cands if c.accepted]
    if not acc:
        diag = diagnose_full_loop(inp, spec, cands)
        best = max(
            (c for c in cands if c.K is not None), key=lambda c: -c.spectral_radius, default=None
        )
        return SynthesisResult(False, None if best is None else best.K, None,
                               None if best is None else best.lmi.certificate, cands, diag,
                               time.perf_counter() - t_start, box_info)  # fmt: skip
    # refine
    if spec.accuracy_weight == 0:
        best = min(acc, key=lambda c: c.alpha)
        rejected = [c.alpha for c in cands if c.lmi_ok and not c.accepted and c.alpha < best.alpha]
        lo = max(rejected) if rejected else None
        if lo is not None:
            hi = best.alpha
            for _ in range(spec.bisection_steps):
                mid = float(np.sqrt(lo * hi))
                c = run(mid)
                if c.accepted:
                    hi, best = mid, c
                else:
                    lo = mid
    else:
        best = min(acc, key=lambda c: c.objective)
        tried = sorted(c.alpha for c in cands if c.lmi_ok)
        i = tried.index(best.alpha)
        lo, hi = tried[max(i - 1, 0)], tried[min(i + 1, len(tried) - 1)]
        # golden-section search on log(alpha) over the accepted neighbourhood
        g = (np.sqrt(5) - 1) / 2
        a, b = np.log(lo), np.log(hi)
        for _ in range(spec.bisection_steps):
            if b - a < 1e-3:
                break
            x1, x2 = b - g * (b - a), a + g * (b - a)
            c1, c2 = run(float(np.exp(x1))), run(float(np.exp(x2)))
            a, b = _golden_step(a, b, x1, x2, c1, c2, cands)
        best = min((c for c in cands if c.accepted), key=lambda c: c.objective)
    assert best.K is not None
    full = full_loop_certificate(affV, best.K, spec.full_loop_decay)
    cert = combine("robust_k_e", [best.lmi.certificate, full])
    cert.notes.append(
        f"full loop: interior scan of {S.shape[0]} seeded plants, worst max real part "
        f"{best.max_real:.4g} 1/s, worst spectral radius {best.spectral_radius:.8f}"
    )
    cert.notes.append(_exactness_note(exact, err_M, len(Mv)))
    cert.matrices["k_e"] = best.K
    success = bool(cert.ok and best.accepted)
    diag = None if success else diagnose_certificate(cert, best, spec)
    return SynthesisResult(success, best.K, best.alpha, cert, cands, diag,
                           time.perf_counter() - t_start, box_info)  # fmt: skip


def _exactness_note(exact: bool, err_M: float | None, n_vertices: int) -> str:
    if exact:
        return (
            f"error model multi-affine in the box coordinates (error {err_M:.2g}): the "
            f"{n_vertices} vertex matrices span the whole box"
        )
    why = "not measured" if err_M is None else f"error {err_M:.2g}"
    return (
        f"error model not shown multi-affine ({why}): the error-dynamics LMI holds at "
        f"{n_vertices} vertex and interior matrices, not provably on the whole box"
    )


def diagnose_certificate(cert: Certificate, best: Candidate, spec: SynthesisSpec) -> dict:
    """The search accepted a gain by eigenvalues but its certificate did not pass: which
    checks failed and by how much."""
    failed = cert.failed
    worst = min(failed, key=lambda c: c.margin) if failed else None
    d: dict[str, Any] = {
        "stage": "certificate",
        "status": cert.status,
        "decay_rate": best.alpha,
        "failed_checks": [c.name for c in failed][:20],
        "n_failed_checks": len(failed),
        "worst_check": None if worst is None else worst.as_dict(),
        "worst_max_real": best.max_real,
        "worst_spectral_radius": best.spectral_radius,
    }
    if cert.status not in ACCEPTED_STATUS:
        what = f"solver status {cert.status}"
    elif worst is not None:
        what = (
            f"{len(failed)} check(s) failed, worst {worst.name} "
            f"(relative margin {worst.margin:.3g}, needed > {worst.tol:.3g})"
        )
    else:
        what = "no checks"
    d["message"] = (
        f"the gain at decay rate {best.alpha:.4g} 1/s meets the eigenvalue acceptance "
        f"(worst max real part {best.max_real:.6g} 1/s, required < "
        f"{-spec.full_loop_decay:g}) but its certificate does not hold: {what}"
    )
    return d


def diagnose_error_lmi(family, box: UncertaintyBox, spec: SynthesisSpec, failed: Candidate) -> dict:
    """Why the error-dynamics LMI at the requested decay rate failed: the solver status,
    the constraint families that are infeasible on their own, the vertices that are
    infeasible alone, the largest feasible decay rate and the largest feasible box scale."""
    A11, Mv, Cv = error_vertices(family, box, with_coords=True)
    status = failed.lmi.certificate.status if failed.lmi is not None else "n/a"
    out: dict[str, Any] = {"stage": "error_dynamics_lmi", "status": status}
    # constraint families alone
    fams = {"decay": [], "disk": [Region.disk(spec.disk_radius, spec.disk_center)]}
    if spec.sector_deg is not None:
        fams["sector"] = [Region.sector(spec.sector_deg)]
    alone = {}
    for k, regs in fams.items():
        sf = PolytopicStateFeedback([A11] * len(Mv), list(Mv), regs, solver=spec.solver,
                                    with_decay=(k == "decay"))  # fmt: skip
        alone[k] = bool(sf.solve(spec.decay_rate if k == "decay" else 0.0).ok)
    out["feasible_alone"] = alone
    # vertices alone
    sf_all = [PolytopicStateFeedback([A11], [M], spec.regions(), solver=spec.solver) for M in Mv]
    bad = [i for i, sf in enumerate(sf_all) if not sf.solve(spec.decay_rate).ok]
    out["infeasible_vertices"] = [box.describe(Cv[i : i + 1]) for i in bad[:8]]
    out["n_infeasible_vertices"] = len(bad)
    out["n_error_vertices"] = len(Mv)
    # largest decay rate
    sf, _ = error_lmi(family, box, spec)
    if sf.solve(0.0).ok:
        out["largest_decay_rate"] = bisect(sf.feasible, 0.0, spec.decay_rate, 1e-3)
    else:
        out["largest_decay_rate"] = None

    # largest box at the requested decay rate
    def feas_box(s: float) -> bool:
        b = box.scaled(s)
        sfb, _ = error_lmi(family, b, spec)
        return sfb.feasible(spec.decay_rate)

    out["largest_box_scale"] = bisect(feas_box, 0.0, 1.0, 1e-2) if feas_box(1e-9) else 0.0
    out["message"] = _diag_message(out, spec)
    return out


def _diag_message(d: dict, spec: SynthesisSpec) -> str:
    parts = [f"error-dynamics LMI infeasible at decay rate {spec.decay_rate:g} 1/s"]
    bad = [k for k, v in d.get("feasible_alone", {}).items() if not v]
    if bad:
        parts.append("infeasible on their own: " + ", ".join(bad))
    if d.get("n_infeasible_vertices"):
        parts.append(
            f"{d['n_infeasible_vertices']} of {d['n_error_vertices']} error-model vertices are "
            "infeasible on their own"
        )
    if d.get("largest_decay_rate") is not None:
        parts.append(f"largest feasible decay rate {d['largest_decay_rate']:.4g} 1/s")
    parts.append(
        f"largest feasible box: {d.get('largest_box_scale', 0):.3g} x the configured ranges"
    )
    return "; ".join(parts)


def diagnose_full_loop(inp: AnalysisInputs, spec: SynthesisSpec, cands: list[Candidate]) -> dict:
    """No decay rate gave a robustly stable full loop: report the best candidate, where it
    fails, what drives it and the largest box it (or any candidate) holds."""
    fam, box = inp.family, inp.box
    tried = [c for c in cands if c.K is not None and c.lmi_ok]
    best = min(tried, key=lambda c: max(c.max_real, float(sampled_rate(c.spectral_radius, fam.dt))))
    ana = analyse_gain(AnalysisInputs(fam, box, inp.noise, None, min(inp.samples, 200), inp.seed),
                       best.K, "best candidate", detail=False)  # fmt: skip
    scale = max(
        largest_stable_box(fam, c.K, box, s_hi=1.0, decay=spec.full_loop_decay) for c in tried
    )
    V = box.vertex_coords()
    sc = _scan_points(fam, best.K, box, V)
    margin = np.maximum(sc.max_real, sc.rate)
    d = {
        "stage": "full_loop",
        "best_decay_rate": best.alpha,
        "best_k_e": best.K,
        "worst_max_real": best.max_real,
        "worst_spectral_radius": best.spectral_radius,
        "worst_plant": ana["worst_case"]["worst_sampled_at"],
        "drivers": attribution(box, sc, margin),
        "largest_box_scale": scale,
        "decay_rates_tried": [c.alpha for c in tried],
    }
    d["message"] = (
        f"no decay rate in [{spec.decay_rate:g}, {max(d['decay_rates_tried']):.4g}] 1/s gives "
        f"a full loop with decay {spec.full_loop_decay:g} 1/s at every vertex and sample; "
        f"best worst-case max real part {best.max_real:.4g} 1/s, "
        f"spectral radius {best.spectral_radius:.6f}; "
        f"driven by {', '.join(d['drivers']['ranking'][:3])}; the largest box that can be "
        f"handled is {scale:.3g} x the configured ranges"
    )
    return d


def tradeoff(inp: AnalysisInputs, spec: SynthesisSpec, alphas: Sequence[float]) -> list[dict]:
    """The noise/accuracy trade-off: for each decay rate, the minimum-gain k_e of the error
    LMI, its worst-case full-loop margins over vertices and samples, and the noise and
    excitation RMS of u and e (nominal plant and worst vertex)."""
    fam, box = inp.family, inp.box
    sf, _ = error_lmi(fam, box, spec)
    V = box.vertex_coords()
    S = box.sample_coords(inp.samples, inp.seed)
    nom = box.nominal_coords()[None]
    aff = affine_loops(fam, box.params(np.vstack([nom, V, S])))
    rows = []
    for a in alphas:
        res = sf.solve(float(a))
        row: dict[str, Any] = {"alpha": float(a), "lmi_ok": res.ok}
        if res.K is not None and res.ok:
            K = res.K
            ac, rs = aff.margins(K)
            st = (ac < 0) & (rs < 1)
            rms = loop_rms(aff.sampled.at(K), inp.noise, inp.excitation, st)
            row.update(
                k_e=K,
                k_e_frobenius=float(np.linalg.norm(K)),
                max_real_worst=float(ac[1:].max()),
                spectral_radius_worst=float(rs[1:].max()),
                stable_fraction=float(np.mean(st[1:])),
                u_noise_nominal=float(np.max(rms["u_noise"][0])),
                e_noise_nominal=float(np.max(rms["e_noise"][0])),
                e_excitation_nominal=float(np.max(rms["e_excitation"][0])),
                e_excitation_worst=float(np.nanmax(rms["e_excitation"][1 : 1 + V.shape[0]]))
                if st[1 : 1 + V.shape[0]].any()
                else float("nan"),
                u_noise_worst=float(np.nanmax(rms["u_noise"][1 : 1 + V.shape[0]]))
                if st[1 : 1 + V.shape[0]].any()
                else float("nan"),
            )
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------
# Monte Carlo validation
# ---------------------------------------------------------------------------------------


def simulate_j2(
    family, k_e: np.ndarray, p: np.ndarray, sim, cache: dict | None = None
) -> dict[str, Any]:
    """Time simulation of any family's sampled loop for one plant row ``p``: the random
    excitation of ``sim.excitation`` (band-limited velocity, seeded) into the family's
    target inputs and white sensor noise of ``sim.noise``; J2 per line (%), e and u RMS.
    ``cache`` (a dict, kept by the caller over several plants): the excitation filter and
    the seeded input record, which are the same for every plant, built once."""
    dt = family.dt
    ex = sim.excitation
    cache = {} if cache is None else cache
    fkey = ("filter", tuple(ex.band_hz), ex.filter_order, ex.rms_velocity, dt)
    if fkey not in cache:
        cache[fkey] = excitation_filter(ex.band_hz, ex.filter_order, ex.rms_velocity, dt)
    filt = cache[fkey]
    _, samp = family.loops(k_e, np.atleast_2d(p))
    one = StateSpace(samp.A[0], samp.B[0], samp.C[0], samp.D[0], samp.inputs, samp.outputs, dt)
    aug = series_input(filt, one, list(family.target().inputs))
    n = int(round(sim.duration_s / dt))
    wkey = ("input", n, aug.inputs, ex.seed, sim.noise.displacement_std, sim.noise.force_std)
    if wkey not in cache:  # read only below
        w = white_noise(n, len(aug.inputs), ex.seed)
        w[:, aug.input_index("n_z")] *= sim.noise.displacement_std
        w[:, aug.input_index("n_F")] *= sim.noise.force_std
        w.setflags(write=False)
        cache[wkey] = w
    w = cache[wkey]
    y = simulate_discrete(aug.A, aug.B, aug.C, aug.D, w)
    skip = int(min(1.0, 0.1 * (n - 1) * dt) / dt)
    out: dict[str, Any] = {"J2_pct": [], "e_rms": [], "u_rms": []}
    for i in range(family.m):
        col = {k: aug.output_index(f"{k}[{i}]")[0] for k in ("z_N", "z_P", "e", "u")}
        zN, zP = y[skip:, col["z_N"]], y[skip:, col["z_P"]]
        # J2 alone: the value of sync_metrics(zN, zP, dt).J2_rms_error_pct, without the
        # cross-correlation of J1, which is not reported here
        out["J2_pct"].append(rms_error_pct(zN, zP))
        out["e_rms"].append(float(np.std(y[skip:, col["e"]])))
        out["u_rms"].append(float(np.std(y[skip:, col["u"]])))
    return out


def monte_carlo(
    inp: AnalysisInputs,
    gains: dict[str, np.ndarray],
    rig_cfg=None,
    time_simulations: int = 0,
    scans: dict[str, dict] | None = None,
) -> dict[str, dict]:
    """Plants sampled in the box (seeded), sensor noise on: stability of every sample
    (continuous and sampled loop), noise-induced RMS of u and e and excitation-induced RMS of e
    from Lyapunov equations, and J2 from time simulations of the first ``time_simulations``
    stable samples (:func:`simulate_j2`, with the simulation settings of ``rig_cfg``).
    ``scans``: per gain name, the ``keep`` of :func:`analyse_gain` for the same gain (its
    interior plants are these samples), reused instead of evaluated again."""
    fam, box = inp.family, inp.box
    C = box.sample_coords(inp.samples, inp.seed)
    P = box.params(C)
    out: dict[str, dict] = {}
    sim_cache: dict = {}  # the excitation filter and input record of the J2 simulations
    for name, K in gains.items():
        K = np.asarray(K, float)
        kept = (scans or {}).get(name)
        if kept and np.array_equal(kept["k_e"], K) and np.array_equal(kept["coords"], C):
            ac, rs, rms = kept["max_real"], kept["spectral_radius"], kept["rms"]
            st = (ac < 0) & (rs < 1)
        else:
            cont, samp = fam.loops(K, P)
            ac = eigvals_batch(cont.A).real.max(-1)
            rs = np.abs(eigvals_batch(samp.A)).max(-1)
            st = (ac < 0) & (rs < 1)
            rms = loop_rms(samp, inp.noise, inp.excitation, st)
        res: dict[str, Any] = {
            "k_e": K,
            "n": int(P.shape[0]),
            "stable_fraction": float(np.mean(st)) if st.size else float("nan"),
            "n_unstable": int(np.sum(~st)),
            "max_real": ac,
            "spectral_radius": rs,
            "sampled_rate": sampled_rate(rs, fam.dt),
            "u_noise_rms": rms["u_noise"],
            "e_noise_rms": rms["e_noise"],
            "e_excitation_rms": rms["e_excitation"],
            "coords": C,
        }
        if time_simulations and rig_cfg is not None:
            sims = []
            for i in np.where(st)[0][:time_simulations]:
                sims.append(simulate_j2(fam, K, P[i], rig_cfg.simulation, sim_cache))
            res["J2_pct"] = np.array([s["J2_pct"] for s in sims]) if sims else np.zeros((0, fam.m))
            res["sim_e_rms"] = (
                np.array([s["e_rms"] for s in sims]) if sims else np.zeros((0, fam.m))
            )
        out[name] = res
    return out


def summarise_mc(mc: dict) -> dict:
    """Scalar summary of one gain's Monte Carlo result (JSON/table)."""
    st = np.isfinite(mc["u_noise_rms"][:, 0])
    q = lambda x: (  # noqa: E731
        {
            "median": float(np.nanmedian(x)),
            "p95": float(np.nanpercentile(x, 95)),
            "max": float(np.nanmax(x)),
        }
        if np.any(np.isfinite(x))
        else None
    )
    d = {
        "n": mc["n"],
        "stable_fraction": mc["stable_fraction"],
        "n_unstable": mc["n_unstable"],
        "max_real_worst": float(np.max(mc["max_real"])) if mc["n"] else None,
        "spectral_radius_worst": float(np.max(mc["spectral_radius"])) if mc["n"] else None,
        "u_noise_rms": q(np.max(mc["u_noise_rms"][st], axis=1)) if st.any() else None,
        "e_noise_rms": q(np.max(mc["e_noise_rms"][st], axis=1)) if st.any() else None,
        "e_excitation_rms": q(np.max(mc["e_excitation_rms"][st], axis=1)) if st.any() else None,
    }
    if "J2_pct" in mc and mc["J2_pct"].size:
        d["J2_pct"] = q(np.max(mc["J2_pct"], axis=1))
        d["n_time_simulations"] = int(mc["J2_pct"].shape[0])
    return d


# ---------------------------------------------------------------------------------------
# From a config
# ---------------------------------------------------------------------------------------


def box_from_config(cfg) -> UncertaintyBox:
    """The uncertainty box of a :class:`~rpb_opt.config.robust.RobustConfig` over the rig's
    plant parameters."""

    base = param_vector(cfg.rig.plant_params())
    pars = []
    for name, spec in cfg.uncertainty.items():
        coord = "linear" if spec.coordinate == "auto" else spec.coordinate
        if spec.scales is not None:
            lo, hi = (1 - spec.rel, 1 + spec.rel) if spec.rel is not None else spec.bounds
            pars.append(UncertainParameter(name, tuple(spec.scales), 1.0, lo, hi, "factor", coord))
        else:
            nom = spec.nominal if spec.nominal is not None else float(base[PARAM_NAMES.index(name)])
            if spec.rel is not None:
                lo, hi = nom * (1 - spec.rel), nom * (1 + spec.rel)
            elif spec.abs is not None:
                lo, hi = nom - spec.abs, nom + spec.abs
            else:
                lo, hi = spec.bounds
            base[PARAM_NAMES.index(name)] = nom
            pars.append(UncertainParameter(name, (name,), nom, lo, hi, "value", coord))
    return UncertaintyBox(tuple(pars), base, PARAM_NAMES)


def family_from_config(cfg) -> RigLoopFamily:
    rig = cfg.rig
    return RigLoopFamily(
        rig.design_params(),
        cfg.dt,
        cfg.delay_samples,
        rig.controller.numerical_realisation,
        rig.controller.feedforward_states,
        tuple(rig.controller.poles),
    )


def spec_from_config(cfg) -> SynthesisSpec:
    s = cfg.synthesis
    return SynthesisSpec(
        decay_rate=s.decay_rate,
        disk_radius=cfg.disk_radius(),
        disk_center=s.disk_center,
        sector_deg=s.sector_deg,
        solver=s.solver,
        noise_weight=s.noise_weight,
        accuracy_weight=s.accuracy_weight,
        full_loop_decay=s.full_loop_decay,
        max_decay_rate=s.max_decay_rate,
        check_samples=s.check_samples,
        grid_points=s.grid_points,
        bisection_steps=s.bisection_steps,
        seed=cfg.monte_carlo.seed,
    )


def inputs_from_config(cfg) -> tuple[AnalysisInputs, dict]:
    """Family, box (coordinates chosen for multi-affinity), noise and excitation of a config."""

    fam = family_from_config(cfg)
    fixed = {n: s.coordinate for n, s in cfg.uncertainty.items() if s.coordinate != "auto"}
    box, info = prepare_box(fam, box_from_config(cfg), fixed)
    exc = cfg.rig.simulation.excitation
    filt = excitation_filter(exc.band_hz, exc.filter_order, exc.rms_velocity, cfg.dt)
    noise = (cfg.noise.displacement_std, cfg.noise.force_std)
    inp = AnalysisInputs(fam, box, noise, filt, cfg.monte_carlo.samples, cfg.monte_carlo.seed)
    return inp, info
