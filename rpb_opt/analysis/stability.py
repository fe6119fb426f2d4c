"""Lateral stability of the bogie: root locus, hunting mode, linear critical speed, damping.

The linear critical speed is the lowest speed at which the least-damped eigenvalue of
``A(V) = A0 + A1/V`` crosses into the right half plane (a Hopf point for hunting). It is found
by a bracketed root search: a scan of ``bracket_points`` speeds finds the first sign change of
the spectral abscissa ``g(V) = max Re eig A(V)``; inside that bracket Newton on the real
part of the crossing eigenvalue (:mod:`rpb_opt.analysis.crossing`) solves ``g(V) = 0``, with
Brent's method (``scipy.optimize.brentq``, to the tolerance asked for) as the fallback.
The eigenvalue problems of the scan and of Newton go to the compiled solver of
:mod:`rpb_opt.analysis.eigvals_small` (LAPACK's algorithm, one call per pass for all speeds
and designs, the balancing kept per design).
Hunting frequency and wavelength are those of the crossing eigenvalue; the mode is named
from its eigenvector by the kinetic-energy share of wheelsets, frame and car body (Iwnicki
(ed.), *Handbook of Railway Vehicle Dynamics*, 2006: car-body ("primary") and bogie
("secondary") hunting).

:func:`bogie_metrics` gathers every number the parameter study uses in one flat dict.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rpb_opt.analysis.crossing import (
    KMH,
    Crossing,
    SpeedRangeError,
    first_crossing,
    newton_crossing,
    newton_crossings,
    scan_brackets,
)
from rpb_opt.analysis.curving import steady_curving
from rpb_opt.analysis.eigvals_small import AffineEigenvalues
from rpb_opt.config.bogie import BogieConfig
from rpb_opt.errors import AnalysisError
from rpb_opt.models.bogie import BogieSystem, contact_from_config, system_from_config

# Eigenvalues smaller than this fraction of the spectral radius are structural zeros (a body
# without restraint), not modes that can cross the imaginary axis.
_NEUTRAL_REL = 1e-11
SCAN_STRIDE = 3  # the bracket scan evaluates every third speed first (crossing._strided_scan)
_REAL_REL = 1e-7  # |Im| below this fraction of |lambda|: a real (non-oscillatory) eigenvalue


@dataclass(frozen=True)
class ModeShape:
    """An eigenvalue and what moves in it (kinetic-energy shares per body group)."""

    eigenvalue: complex
    frequency_hz: float
    damping_ratio: float
    shares: dict[str, float]
    kind: str

    @property
    def description(self) -> str:
        parts = ", ".join(f"{k.replace('_', ' ')} {v:.0%}" for k, v in self.shares.items())
        return f"{self.kind} ({parts} of the kinetic energy)"


@dataclass(frozen=True)
class CriticalSpeed:
    """Linear critical speed and the mode that becomes unstable there."""

    speed: float  # m/s
    frequency: float  # Hz
    wavelength: float  # m (inf for a non-oscillatory crossing)
    mode: ModeShape
    bracket: tuple[float, float]  # m/s
    evaluations: int  # eigenvalue problems solved

    @property
    def speed_kmh(self) -> float:
        return self.speed / KMH


@dataclass(frozen=True)
class LeastDamping:
    """The least-damped eigenvalue at one speed."""

    speed: float  # m/s
    damping_ratio: float
    frequency_hz: float
    mode: ModeShape


@dataclass(frozen=True)
class RootLocus:
    speeds: np.ndarray  # m/s, (n,)
    eigenvalues: np.ndarray  # (n, n_state), complex
    hunting: np.ndarray  # (n,), complex: eigenvalue identified as hunting at each speed
    hunting_wheelset_share: np.ndarray  # (n,)


@dataclass(frozen=True)
class ConicityWorstCase:
    conicities: np.ndarray
    critical_speeds: np.ndarray  # m/s (nan: not bracketed, see status)
    damping_ratios: np.ndarray  # least damping ratio at the operating speed
    status: tuple[str, ...]  # "ok" | "stable over range" | "unstable at lowest speed"

    @property
    def worst_critical_speed(self) -> float:
        """Lowest critical speed (nan if some conicity is unstable at the lowest speed)."""
        return float(np.min(self.critical_speeds))

    @property
    def worst_critical_conicity(self) -> float:
        return float(self.conicities[int(np.argmin(self.critical_speeds))])

    @property
    def worst_damping_ratio(self) -> float:
        return float(np.min(self.damping_ratios))

    @property
    def worst_damping_conicity(self) -> float:
        return float(self.conicities[int(np.argmin(self.damping_ratios))])


def _relevant(eigs: np.ndarray) -> np.ndarray:
    """Mask of eigenvalues that are not structural zeros (along the last axis)."""
    radius = np.max(np.abs(eigs), axis=-1, keepdims=True)
    return np.abs(eigs) > _NEUTRAL_REL * radius


def spectral_abscissa(system: BogieSystem, speeds: Sequence[float] | np.ndarray) -> np.ndarray:
    """``max Re eig A(V)`` at each speed (m/s), structural zero eigenvalues excluded."""
    v = np.atleast_1d(np.asarray(speeds, dtype=float))
    if np.any(v <= 0):
        raise AnalysisError("speeds must be > 0 m/s")
    A0, A1 = system.affine_state_matrices()
    return _abscissa(AffineEigenvalues(A0[None], A1[None]), np.zeros(v.size, dtype=int), v)


def _abscissa(solver: AffineEigenvalues, design: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """Spectral abscissa of the systems ``design`` of ``solver`` at ``speeds`` (the
    compiled eigenvalue solver of :mod:`rpb_opt.analysis.eigvals_small`), structural zero
    eigenvalues excluded as by :func:`_relevant`."""
    return solver.abscissa(design, speeds, _NEUTRAL_REL)


@functools.cache
def _body_groups(dof_names: tuple[str, ...]) -> tuple[tuple[str, list[int]], ...]:
    """Degrees of freedom of each body group present (wheelsets, frame, car body)."""
    groups = {"wheelsets": ("w1", "w2"), "frame": ("frame",), "car_body": ("car_body",)}
    out = []
    for label, bodies in groups.items():
        idx = [i for i, name in enumerate(dof_names) if name.split(".")[0] in bodies]
        if idx:
            out.append((label, idx))
    return tuple(out)


def _shares(system: BogieSystem, vector: np.ndarray) -> dict[str, float]:
    n_dof = system.model.n_dof
    energy = system.mass_diagonal * np.abs(vector[:n_dof]) ** 2
    total = float(energy.sum()) or 1.0
    return {
        label: float(energy[idx].sum()) / total
        for label, idx in _body_groups(system.model.dof_names)
    }


def kinematic_frequencies(system: BogieSystem, speed: float) -> tuple[float, float]:
    """Kinematic (Klingel) frequencies ``V / Lambda`` of the rigid bogie and of the free
    wheelset at ``speed`` (Hz): the band in which a hunting mode oscillates."""
    r0, l0 = system.value("wheelset.rolling_radius"), system.value("wheelset.half_gauge")
    lam, a = system.value("wheel_rail.conicity"), system.value("frame.half_wheelbase")
    return speed / rigid_bogie_wavelength(r0, l0, lam, a), speed / klingel_wavelength(r0, l0, lam)


def _classify(
    system: BogieSystem, speed: float, eigenvalue: complex, shares: dict[str, float]
) -> str:
    """Name a mode: hunting if it oscillates near the kinematic frequencies (between 0.3 times
    the rigid bogie's and twice the free wheelset's), else a suspension mode; the body group
    with the largest kinetic-energy share qualifies the name."""
    if abs(eigenvalue.imag) <= _REAL_REL * abs(eigenvalue):
        return "divergence (non-oscillatory)" if eigenvalue.real > 0 else "non-oscillatory mode"
    f = abs(eigenvalue.imag) / (2 * math.pi)
    f_rigid, f_wheelset = kinematic_frequencies(system, speed)
    car, wheelsets = shares.get("car_body", 0.0), shares.get("wheelsets", 0.0)
    if 0.3 * f_rigid <= f <= 2.0 * f_wheelset:
        if car > 0.5:
            return "car-body hunting"
        if wheelsets > 0.8 or not system.model.topology.frame_free:
            return "wheelset hunting"
        return "bogie hunting"
    dominant = max(shares, key=lambda k: shares[k])
    return {"car_body": "car-body", "frame": "frame", "wheelsets": "wheelset"}[dominant] + " mode"


def mode_shape(
    system: BogieSystem, speed: float, eigenvalue: complex, vector: np.ndarray
) -> ModeShape:
    """Eigenvalue, damping ratio, kinetic-energy shares and name of one mode at ``speed``."""
    shares = _shares(system, vector)
    mag = abs(eigenvalue)
    return ModeShape(
        eigenvalue=complex(eigenvalue),
        frequency_hz=abs(eigenvalue.imag) / (2 * math.pi),
        damping_ratio=-eigenvalue.real / mag if mag > 0 else 0.0,
        shares=shares,
        kind=_classify(system, speed, eigenvalue, shares),
    )


def _eig(system: BogieSystem, speed: float) -> tuple[np.ndarray, np.ndarray]:
    eigs, vecs = np.linalg.eig(system.state_matrix(speed))
    keep = _relevant(eigs)
    return eigs[keep], vecs[:, keep]


def critical_speed(
    system: BogieSystem,
    speed_range: tuple[float, float],
    *,
    tol: float = 1e-3,
    bracket_points: int = 24,
    stride: int = SCAN_STRIDE,
) -> CriticalSpeed:
    """Lowest speed in ``speed_range`` (m/s) where the least-damped mode becomes unstable.
    The scan of ``bracket_points`` speeds evaluates every ``stride``-th first (1: all).

    Raises :class:`SpeedRangeError` (an :class:`AnalysisError`) if the range does not bracket
    a crossing (unstable already at its lower end, or stable up to its upper end).
    """
    A0, A1 = system.affine_state_matrices()
    solver = AffineEigenvalues(A0[None], A1[None])  # one balancing for every speed
    found: list[Crossing] = []

    def newton(bracket, g_bracket):  # Newton on the crossing eigenvalue (crossing.py)
        c = newton_crossing(A0, A1, bracket, g_bracket, tol, _relevant, solver=solver)
        if c is None:
            return None
        found.append(c)
        return c.speed, c.evaluations

    v_c, (a, b), calls = first_crossing(
        lambda v: _abscissa(solver, np.zeros(len(v), dtype=int), v),
        speed_range,
        tol=tol,
        bracket_points=bracket_points,
        refine=newton,
        stride=stride,
    )
    if found:  # the crossing eigenvalue and vector at v_c are the Newton iteration's last
        mode = mode_shape(system, v_c, found[0].eigenvalue, found[0].vector)
        calls -= 1
    else:
        eigs, vecs = _eig(system, v_c)
        k = int(np.argmax(eigs.real))
        mode = mode_shape(system, v_c, eigs[k], vecs[:, k])
    freq = mode.frequency_hz
    return CriticalSpeed(
        speed=v_c,
        frequency=freq,
        wavelength=v_c / freq if freq > 0 else math.inf,
        mode=mode,
        bracket=(a, b),
        evaluations=calls + 1,
    )


def critical_speed_batch(
    systems: Sequence[BogieSystem],
    speed_range: tuple[float, float],
    *,
    tol: float = 1e-3,
    bracket_points: int = 24,
    stride: int = SCAN_STRIDE,
) -> list[CriticalSpeed | SpeedRangeError]:
    """:func:`critical_speed` of many designs, with the eigenvalue problems of every scan
    pass and Newton step of all designs in one batched call each; per design the result
    :func:`critical_speed` returns, or the :class:`SpeedRangeError` it would raise. A design
    whose Newton iteration does not converge takes :func:`critical_speed` (its Brent
    fallback)."""
    if tol <= 0:
        raise AnalysisError("critical speed needs bracket_points >= 2 and tol > 0")
    if not systems:
        return []
    sizes = [s.affine_state_matrices()[0].shape[0] for s in systems]
    if len(set(sizes)) > 1:  # designs with different state counts: one batch per count
        out: list[CriticalSpeed | SpeedRangeError] = [None] * len(systems)  # type: ignore[list-item]
        for size in set(sizes):
            idx = [i for i, k in enumerate(sizes) if k == size]
            part = critical_speed_batch(
                [systems[i] for i in idx],
                speed_range,
                tol=tol,
                bracket_points=bracket_points,
                stride=stride,
            )
            for i, r in zip(idx, part, strict=True):
                out[i] = r
        return out
    A0 = np.stack([s.affine_state_matrices()[0] for s in systems])
    A1 = np.stack([s.affine_state_matrices()[1] for s in systems])

    solver = AffineEigenvalues(A0, A1)  # one balancing per design for every speed
    scans = scan_brackets(
        lambda d, v: _abscissa(solver, d, v),
        len(systems),
        speed_range,
        bracket_points=bracket_points,
        stride=stride,
    )
    idx = [i for i, r in enumerate(scans) if not isinstance(r, SpeedRangeError)]
    found = newton_crossings(
        A0[idx],
        A1[idx],
        [scans[i][0] for i in idx],
        [scans[i][1] for i in idx],
        tol,
        _relevant,
        solver=solver,
        designs=np.array(idx, dtype=int),
    )
    res: list[CriticalSpeed | SpeedRangeError] = list(scans)  # type: ignore[arg-type]
    for i, c in zip(idx, found, strict=True):
        if c is None:
            res[i] = critical_speed(
                systems[i], speed_range, tol=tol, bracket_points=bracket_points, stride=stride
            )
            continue
        mode = mode_shape(systems[i], c.speed, c.eigenvalue, c.vector)
        freq = mode.frequency_hz
        res[i] = CriticalSpeed(
            speed=c.speed,
            frequency=freq,
            wavelength=c.speed / freq if freq > 0 else math.inf,
            mode=mode,
            bracket=scans[i][0],
            evaluations=scans[i][2] + c.evaluations,
        )
    return res


def least_damping(system: BogieSystem, speed: float) -> LeastDamping:
    """Smallest damping ratio ``-Re/|lambda|`` over the modes at ``speed`` (m/s)."""
    eigs, vecs = _eig(system, speed)
    zeta = -eigs.real / np.abs(eigs)
    k = int(np.argmin(zeta))
    mode = mode_shape(system, speed, eigs[k], vecs[:, k])
    return LeastDamping(speed, float(zeta[k]), mode.frequency_hz, mode)


def _mac(system: BogieSystem, u: np.ndarray, v: np.ndarray) -> float:
    """Modal assurance criterion of two mode shapes (mass-weighted displacement parts)."""
    n = system.model.n_dof
    m = system.mass_diagonal
    a, b = u[:n], v[:n]
    num = abs(np.vdot(a, m * b)) ** 2
    den = float(np.vdot(a, m * a).real * np.vdot(b, m * b).real)
    return num / den if den > 0 else 0.0


def root_locus(
    system: BogieSystem, speeds: Sequence[float] | np.ndarray, seed_speed: float | None = None
) -> RootLocus:
    """Eigenvalues against speed with the hunting mode followed by its eigenvector.

    The hunting mode is the least-damped oscillatory mode at ``seed_speed`` (default: the
    highest speed, where hunting is the least-damped mode); from there it is tracked to the
    neighbouring speeds by the modal assurance criterion of the eigenvectors, so its branch
    stays the same physical mode where other modes are less damped."""
    v = np.asarray(speeds, dtype=float)
    order = np.argsort(v)
    n = len(system.state_names)
    all_eigs = np.empty((len(v), n), dtype=complex)
    vecs: list[np.ndarray] = [np.empty(0)] * len(v)
    for i, speed in enumerate(v):
        eigs, vec = np.linalg.eig(system.state_matrix(float(speed)))
        all_eigs[i], vecs[i] = eigs, vec
    hunting = np.full(len(v), complex(np.nan, np.nan))
    share = np.full(len(v), np.nan)
    seed = order[-1] if seed_speed is None else int(np.argmin(np.abs(v - seed_speed)))
    eigs = all_eigs[seed]
    osc = np.nonzero(eigs.imag > _REAL_REL * np.abs(eigs))[0]
    if osc.size == 0:
        return RootLocus(v, all_eigs, hunting, share)
    k = int(osc[np.argmin(-eigs[osc].real / np.abs(eigs[osc]))])
    ref = {seed: vecs[seed][:, k]}
    hunting[seed] = eigs[k]
    pos = int(np.nonzero(order == seed)[0][0])
    for path in (order[pos + 1 :], order[:pos][::-1]):
        prev = seed
        for i in path:
            eigs = all_eigs[i]
            cand = np.nonzero(eigs.imag > _REAL_REL * np.abs(eigs))[0]
            if cand.size == 0:
                break
            scores = [_mac(system, ref[prev], vecs[i][:, c]) for c in cand]
            k = int(cand[int(np.argmax(scores))])
            hunting[i], ref[i], prev = eigs[k], vecs[i][:, k], i
    for i in range(len(v)):
        if i in ref:
            k = int(np.argmin(np.abs(all_eigs[i] - hunting[i])))
            share[i] = _shares(system, vecs[i][:, k]).get("wheelsets", 0.0)
    return RootLocus(v, all_eigs, hunting, share)


def worst_case_over_conicity(
    system: BogieSystem,
    conicities: Sequence[float] | np.ndarray,
    *,
    speed_range: tuple[float, float],
    operating_speed: float,
    tol: float = 1e-3,
    bracket_points: int = 24,
    strict: bool = True,
) -> ConicityWorstCase:
    """Critical speed and least damping at ``operating_speed`` for each conicity (new to worn
    wheels). The creep coefficients are held; the contact angle follows the conicity unless it
    was set explicitly. A conicity stable over the whole speed range counts as inf; one
    unstable already at the lowest speed raises with ``strict``, else counts as nan."""
    lam = np.asarray(conicities, dtype=float)
    if lam.size == 0 or np.any(lam <= 0):
        raise AnalysisError("conicities must be > 0")
    speeds = np.empty(lam.size)
    zeta = np.empty(lam.size)
    status: list[str] = []
    systems = [system.with_conicity(float(c)) for c in lam]
    crossings = critical_speed_batch(
        systems, speed_range, tol=tol, bracket_points=bracket_points
    )  # one batched eigenvalue call per scan pass and Newton step for all conicities
    for i, (c, sys_c, cs) in enumerate(zip(lam, systems, crossings, strict=True)):
        zeta[i] = least_damping(sys_c, operating_speed).damping_ratio
        if isinstance(cs, CriticalSpeed):
            speeds[i] = cs.speed
            status.append("ok")
        else:
            exc, stable = cs, cs.stable
            if strict and not stable:
                raise AnalysisError(f"conicity {c:.4g}: {exc}") from None
            speeds[i] = math.inf if stable else math.nan
            status.append("stable over range" if stable else "unstable at lowest speed")
    return ConicityWorstCase(lam, speeds, zeta, tuple(status))


def klingel_wavelength(rolling_radius: float, half_gauge: float, conicity: float) -> float:
    """Kinematic wavelength of a free wheelset, ``2 pi sqrt(r0 l0 / lambda)`` (Klingel 1883)."""
    if conicity <= 0:
        raise AnalysisError("the kinematic wavelength needs a conicity > 0")
    return 2 * math.pi * math.sqrt(rolling_radius * half_gauge / conicity)


def rigid_bogie_wavelength(
    rolling_radius: float, half_gauge: float, conicity: float, half_wheelbase: float
) -> float:
    """Kinematic wavelength of a rigid two-axle bogie, ``2 pi sqrt(r0 l0 (1 + a^2/l0^2) /
    lambda)`` (Wickens 2003)."""
    return klingel_wavelength(rolling_radius, half_gauge, conicity) * math.sqrt(
        1 + (half_wheelbase / half_gauge) ** 2
    )


def bogie_metrics(config: BogieConfig, *, strict: bool = True) -> dict[str, float | str | bool]:
    """Every stability and curving number of ``config`` in one flat dict (SI unless the key
    names the unit). With ``strict=False`` an unbracketed critical speed does not raise: it is
    reported as inf (stable over the range) or nan, with ``critical_speed_status``."""
    an = config.analysis
    system = system_from_config(config)
    rng = (an.speed_range_kmh[0] * KMH, an.speed_range_kmh[1] * KMH)
    tol = an.speed_tolerance_kmh * KMH
    v_op = an.operating_speed_kmh * KMH
    out: dict[str, float | str | bool] = {}
    try:
        cs = critical_speed(system, rng, tol=tol, bracket_points=an.bracket_points)
        out |= {
            "critical_speed_status": "ok",
            "critical_speed_kmh": cs.speed_kmh,
            "critical_speed_ms": cs.speed,
            "hunting_frequency_hz": cs.frequency,
            "hunting_wavelength_m": cs.wavelength,
            "hunting_mode": cs.mode.kind,
            "hunting_mode_description": cs.mode.description,
        }
    except SpeedRangeError as exc:
        if strict:
            raise
        stable = exc.stable
        out |= {
            "critical_speed_status": "stable over range" if stable else "unstable at lowest speed",
            "critical_speed_kmh": math.inf if stable else math.nan,
            "critical_speed_ms": math.inf if stable else math.nan,
            "hunting_frequency_hz": math.nan,
            "hunting_wavelength_m": math.nan,
            "hunting_mode": "",
            "hunting_mode_description": "",
        }
    ld = least_damping(system, v_op)
    out |= {
        "operating_speed_kmh": an.operating_speed_kmh,
        "least_damping_ratio": ld.damping_ratio,
        "least_damped_frequency_hz": ld.frequency_hz,
        "least_damped_mode": ld.mode.kind,
    }
    lam = np.linspace(an.conicity_range[0], an.conicity_range[1], an.conicity_points)
    wc = worst_case_over_conicity(
        system,
        lam,
        speed_range=rng,
        operating_speed=v_op,
        tol=tol,
        bracket_points=an.bracket_points,
        strict=strict,
    )
    out |= {
        "worst_critical_speed_kmh": wc.worst_critical_speed / KMH,
        "worst_critical_conicity": wc.worst_critical_conicity,
        "worst_damping_ratio": wc.worst_damping_ratio,
        "worst_damping_conicity": wc.worst_damping_conicity,
    }
    wr, ws = config.wheel_rail, config.wheelset
    out |= {
        "kinematic_wavelength_wheelset_m": klingel_wavelength(
            ws.rolling_radius, ws.half_gauge, wr.conicity
        ),
        "kinematic_wavelength_rigid_bogie_m": rigid_bogie_wavelength(
            ws.rolling_radius, ws.half_gauge, wr.conicity, config.frame.half_wheelbase
        ),
    }
    contact = contact_from_config(config)
    out |= {
        "axle_load_kn": contact.axle_load / 1e3,
        "creep_f11_mn": contact.coefficients.f11 / 1e6,
        "creep_f22_mn": contact.coefficients.f22 / 1e6,
    }
    if contact.semi_axis_a is not None and contact.semi_axis_b is not None:
        out |= {
            "contact_semi_axis_a_mm": contact.semi_axis_a * 1e3,
            "contact_semi_axis_b_mm": contact.semi_axis_b * 1e3,
        }
    out |= steady_curving(system, an.curve_radius_m, an.cant_deficiency_mm, an).as_metrics()
    return out
