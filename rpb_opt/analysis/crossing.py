"""Speed at which an eigenvalue of ``A(V) = A0 + A1/V`` crosses the imaginary axis, by a
safeguarded Newton iteration on the real part of the crossing eigenvalue.

Inside a bracket ``[a, b]`` with ``g(a) <= 0 < g(b)`` (``g(V)`` the largest real part of
the relevant eigenvalues), the eigenvalue that attains ``g`` at ``V`` is simple and moves
with speed as (first-order perturbation with right and left eigenvectors ``x`` and ``y``,
``y^H x = 1``)

    d lambda / dV = y^H (dA/dV) x = -y^H A1 x / V^2,

so the Newton step is ``-g(V) / Re(d lambda/dV)``. Each step solves one eigenvalue problem
without vectors; ``x`` and ``y`` of the crossing eigenvalue come from one step of inverse
iteration on ``A - lambda I`` (one complex LU factorisation serves both). The iteration
starts at the regula-falsi point of the bracket, keeps the bracket up to date with every
evaluated sign, and takes the bisection point whenever a step would leave it (a switch of
the least-damped branch or a derivative of the wrong sign). It stops once the step is
below ``tol * STEP_FRACTION``: near a simple root the step estimates the error, so the
evaluated speed is then within a small fraction of ``tol`` of the crossing. Without
convergence in ``max_iter`` steps it
returns None and the caller falls back to the bracketed search (Brent).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from rpb_opt.analysis.eigvals_small import AffineEigenvalues
from rpb_opt.errors import AnalysisError

KMH = 1.0 / 3.6  # m/s per km/h

__all__ = [
    "Crossing",
    "newton_crossing",
    "STEP_FRACTION",
    "KMH",
    "SpeedRangeError",
    "first_crossing",
    "scan_brackets",
    "newton_crossings",
]

STEP_FRACTION = 1e-2
MARGIN = 1.0  # coarse intervals with an end above -MARGIN * (largest coarse step of g) are refined


@dataclass(frozen=True)
class Crossing:
    """The crossing speed with the eigen-decomposition evaluated there."""

    speed: float
    eigenvalue: complex  # the crossing eigenvalue at ``speed`` (largest real part)
    vector: np.ndarray  # its right eigenvector
    derivative: complex  # d lambda / dV
    evaluations: int  # eigenvalue problems solved


def newton_crossing(
    A0: np.ndarray,
    A1: np.ndarray,
    bracket: tuple[float, float],
    g_bracket: tuple[float, float],
    tol: float,
    relevant: Callable[[np.ndarray], np.ndarray] | None = None,
    max_iter: int = 12,
    solver: AffineEigenvalues | None = None,
    design: int = 0,
) -> Crossing | None:
    """Crossing speed in ``bracket`` (m/s) with ``g`` given at its ends; ``relevant`` maps
    eigenvalues to the mask of those that count (default: all). The eigenvalues and vectors
    come from ``solver`` (its system ``design``; default: one for ``A0``, ``A1``)."""
    a, b = float(bracket[0]), float(bracket[1])
    ga, gb = float(g_bracket[0]), float(g_bracket[1])
    if not (a < b and ga <= 0.0 < gb):
        return None
    if solver is None:
        solver, design = AffineEigenvalues(np.asarray(A0)[None], np.asarray(A1)[None]), 0
    d = np.array([design])
    v = a - ga * (b - a) / (gb - ga)
    for it in range(1, max_iter + 1):
        speed = np.array([v])
        eigs = solver(d, speed)[0]
        if relevant is not None:
            eigs = eigs[relevant(eigs)]
        lam = complex(eigs[int(np.argmax(eigs.real))])
        g = lam.real
        x, dlam_, ok = solver.vectors(d, speed, np.array([lam]))
        if not ok[0]:
            return None
        dlam = complex(dlam_[0])
        if g <= 0.0:
            a, ga = v, g
        else:
            b, gb = v, g
        slope = dlam.real
        step = -g / slope if slope > 0.0 else np.inf
        if abs(step) <= STEP_FRACTION * tol or b - a <= STEP_FRACTION * tol:
            return Crossing(v, lam, x[0], dlam, it)
        v_new = v + step
        if not a < v_new < b:
            v_new = 0.5 * (a + b)
        v = v_new
    return None


def _coarse_points(speeds: np.ndarray, stride: int) -> np.ndarray:
    """Indices of the grid ``speeds`` a coarse scan evaluates: the first and last, and
    between neighbours at most ``stride`` grid steps and at most ``stride`` mean grid steps
    of 1/V apart. The state matrix is affine in 1/V (``A0 + A1/V``), so its eigenvalues
    move with 1/V: at low speed, where 1/V changes fastest (and where a car-body mode can be
    unstable over a narrow range), every grid speed is evaluated."""
    inv = 1.0 / speeds
    d_inv = stride * (inv[0] - inv[-1]) / (speeds.size - 1)
    keep, last = [0], 0
    for k in range(1, speeds.size):
        if k - last >= stride or inv[last] - inv[k + 1 if k + 1 < speeds.size else k] > d_inv:
            keep.append(k)
            last = k
    if keep[-1] != speeds.size - 1:
        keep.append(speeds.size - 1)
    return np.array(keep)


def _strided_scan(
    abscissa: Callable[[np.ndarray], np.ndarray], speeds: np.ndarray, stride: int
) -> np.ndarray:
    """``g`` on the grid ``speeds`` where the first sign change can be: NaN elsewhere.

    The coarse speeds (:func:`_coarse_points`) are evaluated first, in one call. Then, in a
    second call, the grid speeds inside the first coarse interval that ends positive (they
    locate the grid's bracket) and inside every earlier coarse interval whose larger end
    value lies within ``MARGIN`` times the largest change of ``g`` between neighbouring
    coarse speeds below the crossing: an instability window that fits between two coarse
    speeds must rise and fall by more than its distance from zero there, so an interval well
    below zero is left out. The grid bracket found is then the full scan's, unless a window
    narrower than ``stride`` grid steps peaks between two speeds further below zero than
    that (the agreement with the full scan over random designs is tested)."""
    n = speeds.size
    coarse = _coarse_points(speeds, stride)
    g = np.full(n, np.nan)
    g[coarse] = np.asarray(abscissa(speeds[coarse]), dtype=float)
    idx = _fine_points(coarse, g[coarse])
    if idx.size:
        g[idx] = np.asarray(abscissa(speeds[idx]), dtype=float)
    return g


def _fine_points(coarse: np.ndarray, gc: np.ndarray) -> np.ndarray:
    """Grid indices the second call of :func:`_strided_scan` evaluates, from ``g`` at the
    coarse indices."""
    if gc[0] > 0:
        return np.zeros(0, dtype=int)
    pos = np.nonzero(gc > 0)[0]
    last = int(pos[0]) if pos.size else coarse.size - 1
    steps = np.abs(np.diff(gc[: last if pos.size else last + 1]))  # between negative ends
    scale = MARGIN * float(steps.max()) if steps.size else 0.0
    fine: list[int] = []
    for k in range(last):
        lo_i, hi_i = int(coarse[k]), int(coarse[k + 1])
        if (pos.size and k == last - 1) or max(gc[k], gc[k + 1]) > -scale:
            fine.extend(range(lo_i + 1, hi_i))
    return np.array(fine, dtype=int)


class SpeedRangeError(AnalysisError):
    """The speed range does not bracket the critical speed: ``stable`` is True when the
    system is stable up to the upper end, False when unstable already at the lower end."""

    def __init__(self, message: str, stable: bool) -> None:
        super().__init__(message)
        self.stable = stable


def _range_error(lo: float, hi: float, stable: bool) -> SpeedRangeError:
    where = f"stable up to {hi / KMH:.1f}" if stable else f"already unstable at {lo / KMH:.1f}"
    return SpeedRangeError(
        f"speed range [{lo / KMH:.1f}, {hi / KMH:.1f}] km/h does not bracket the critical "
        f"speed: {where} km/h",
        stable=stable,
    )


def first_crossing(
    abscissa: Callable[[np.ndarray], np.ndarray],
    speed_range: tuple[float, float],
    *,
    tol: float = 1e-3,
    bracket_points: int = 24,
    refine: Callable[[tuple[float, float], tuple[float, float]], tuple[float, int] | None]
    | None = None,
    stride: int = 1,
) -> tuple[float, tuple[float, float], int]:
    """Lowest speed where ``abscissa`` (speeds -> largest real part of the eigenvalues) turns
    positive: ``bracket_points`` speeds bracket the first sign change, brentq solves it to
    ``tol`` (m/s). Returns (speed, bracket, number of abscissa evaluations). Serves any linear
    model whose state matrix depends on speed (the bogie, the DSS-controlled RPB).

    ``refine((a, b), (g(a), g(b)))`` may solve the bracket first (e.g. by Newton, returning
    (speed, evaluations)); when it returns None, brentq does.

    ``stride > 1`` scans a subset of the same grid first, about every ``stride``-th speed
    (see :func:`_strided_scan`): the bracket is the grid's, found with fewer evaluations."""
    lo, hi = (float(speed_range[0]), float(speed_range[1]))
    if not 0 < lo < hi:
        raise AnalysisError(f"speed range must satisfy 0 < low < high, got [{lo}, {hi}] m/s")
    if bracket_points < 2 or tol <= 0:
        raise AnalysisError("critical speed needs bracket_points >= 2 and tol > 0")
    speeds = np.linspace(lo, hi, bracket_points)
    if stride > 1:
        g = _strided_scan(abscissa, speeds, stride)
    else:
        g = np.asarray(abscissa(speeds), dtype=float)
    evaluated = int(np.count_nonzero(~np.isnan(g)))
    if g[0] > 0:
        raise _range_error(lo, hi, stable=False)
    above = np.nonzero(g > 0)[0]
    if above.size == 0:
        raise _range_error(lo, hi, stable=True)
    i = int(above[0])
    a, b = float(speeds[i - 1]), float(speeds[i])
    if refine is not None:
        solved = refine((a, b), (float(g[i - 1]), float(g[i])))
        if solved is not None:
            return solved[0], (a, b), evaluated + solved[1]
    calls = [0]

    def g_scalar(v: float) -> float:
        calls[0] += 1
        return float(np.asarray(abscissa(np.array([v])))[0])

    v_c = brentq(g_scalar, a, b, xtol=tol, rtol=8 * np.finfo(float).eps)
    return v_c, (a, b), evaluated + calls[0]


Scan = tuple[tuple[float, float], tuple[float, float], int]


def scan_brackets(
    abscissa: Callable[[np.ndarray, np.ndarray], np.ndarray],
    designs: int,
    speed_range: tuple[float, float],
    *,
    bracket_points: int = 24,
    stride: int = 1,
) -> list[Scan | SpeedRangeError]:
    """The bracket scan of :func:`first_crossing` for many designs at once: the same grid
    speeds per design (coarse, then fine where :func:`_strided_scan` would look), each pass
    in one call ``abscissa(design indices, speeds)`` (one batched eigenvalue call). Returns
    per design ((a, b), (g(a), g(b)), evaluations), or the :class:`SpeedRangeError` that
    :func:`first_crossing` would raise."""
    lo, hi = (float(speed_range[0]), float(speed_range[1]))
    if not 0 < lo < hi:
        raise AnalysisError(f"speed range must satisfy 0 < low < high, got [{lo}, {hi}] m/s")
    if bracket_points < 2:
        raise AnalysisError("critical speed needs bracket_points >= 2 and tol > 0")
    speeds = np.linspace(lo, hi, bracket_points)
    coarse = _coarse_points(speeds, stride) if stride > 1 else np.arange(speeds.size)
    g = np.full((designs, speeds.size), np.nan)
    if designs == 0:
        return []
    d, k = np.repeat(np.arange(designs), coarse.size), np.tile(coarse, designs)
    g[d, k] = np.asarray(abscissa(d, speeds[k]), dtype=float)
    if stride > 1:
        fine = [_fine_points(coarse, g[i, coarse]) for i in range(designs)]
        d = np.concatenate([np.full(f.size, i) for i, f in enumerate(fine)])
        k = np.concatenate(fine)
        if d.size:
            g[d, k] = np.asarray(abscissa(d, speeds[k]), dtype=float)
    out: list[Scan | SpeedRangeError] = []
    for gd in g:
        above = np.nonzero(gd > 0)[0]
        if gd[0] > 0 or above.size == 0:
            out.append(_range_error(lo, hi, stable=bool(gd[0] <= 0)))
            continue
        i = int(above[0])
        evaluated = int(np.count_nonzero(~np.isnan(gd)))
        out.append(
            ((float(speeds[i - 1]), float(speeds[i])), (float(gd[i - 1]), float(gd[i])), evaluated)
        )
    return out


def newton_crossings(
    A0: np.ndarray,
    A1: np.ndarray,
    brackets: np.ndarray,
    g_brackets: np.ndarray,
    tol: float,
    relevant: Callable[[np.ndarray], np.ndarray] | None = None,
    max_iter: int = 12,
    solver: AffineEigenvalues | None = None,
    designs: np.ndarray | None = None,
) -> list[Crossing | None]:
    """:func:`newton_crossing` for a stack of systems ``A0[i] + A1[i]/V`` with brackets
    ``brackets[i]``: the same iteration, each step one batched eigenvalue call and one
    batched call for the vectors over the systems not yet converged (system ``i`` is
    ``designs[i]`` of ``solver``; default: a solver for ``A0``, ``A1``)."""
    a, b = (np.array(x, dtype=float) for x in np.asarray(brackets, dtype=float).reshape(-1, 2).T)
    ga, gb = (
        np.array(x, dtype=float) for x in np.asarray(g_brackets, dtype=float).reshape(-1, 2).T
    )
    if solver is None:
        solver, designs = AffineEigenvalues(A0, A1), np.arange(a.size)
    designs = np.asarray(designs, dtype=int)
    out: list[Crossing | None] = [None] * a.size
    active = np.flatnonzero((a < b) & (ga <= 0.0) & (gb > 0.0))
    with np.errstate(all="ignore"):
        v = a - ga * (b - a) / (gb - ga)
    for it in range(1, max_iter + 1):
        if active.size == 0:
            break
        vk = v[active]
        eigs = solver(designs[active], vk)
        re = eigs.real if relevant is None else np.where(relevant(eigs), eigs.real, -np.inf)
        lam = eigs[np.arange(active.size), np.argmax(re, axis=1)]
        g = lam.real
        x, dlam, ok = solver.vectors(designs[active], vk, lam)
        neg = g <= 0.0
        a[active] = np.where(neg, vk, a[active])
        ga[active] = np.where(neg, g, ga[active])
        b[active] = np.where(neg, b[active], vk)
        gb[active] = np.where(neg, gb[active], g)
        slope = dlam.real
        with np.errstate(all="ignore"):
            step = np.where(slope > 0.0, -g / slope, np.inf)
        done = ok & (
            (np.abs(step) <= STEP_FRACTION * tol) | (b[active] - a[active] <= STEP_FRACTION * tol)
        )
        for j in np.flatnonzero(done):
            out[int(active[j])] = Crossing(
                float(vk[j]), complex(lam[j]), x[j], complex(dlam[j]), it
            )
        v_new = vk + step
        inside = (a[active] < v_new) & (v_new < b[active])
        v[active] = np.where(inside, v_new, 0.5 * (a[active] + b[active]))
        active = active[ok & ~done]
    return out
