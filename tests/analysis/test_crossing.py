"""Newton on the crossing eigenvalue against the bracketed (Brent) search it replaces."""

import numpy as np
import pytest

from rpb_opt.analysis.crossing import SpeedRangeError, newton_crossing
from rpb_opt.analysis.stability import (
    KMH,
    _relevant,
    critical_speed,
    first_crossing,
    spectral_abscissa,
)
from rpb_opt.config.bogie import load_bogie_config
from rpb_opt.models.bogie import system_from_config

CONFIGS = ("rpb_default.yaml", "roller_rig.yaml")


def _setup(root, name):
    cfg = load_bogie_config(root / "configs/bogie" / name)
    an = cfg.analysis
    rng = (an.speed_range_kmh[0] * KMH, an.speed_range_kmh[1] * KMH)
    return cfg, system_from_config(cfg), rng, an.speed_tolerance_kmh * KMH, an.bracket_points


@pytest.mark.parametrize("name", CONFIGS)
@pytest.mark.parametrize("conicity", [None, 0.2, 0.3, 0.4])
def test_newton_agrees_with_the_bracketed_search(root, name, conicity):
    cfg, system, rng, tol, pts = _setup(root, name)
    if conicity is not None:
        system = system.with_conicity(conicity)
    v_brent, bracket, _ = first_crossing(
        lambda v: spectral_abscissa(system, v), rng, tol=tol, bracket_points=pts
    )
    cs = critical_speed(system, rng, tol=tol, bracket_points=pts)
    assert cs.bracket == bracket
    assert abs(cs.speed - v_brent) <= tol
    assert cs.evaluations < pts + 8  # the bracket scan plus a few Newton steps
    # the mode reported is the one that crosses: its real part vanishes at the speed
    assert abs(cs.mode.eigenvalue.real) < 1e-6 * abs(cs.mode.eigenvalue)
    assert spectral_abscissa(system, [cs.speed - 10 * tol])[0] < 0
    assert spectral_abscissa(system, [cs.speed + 10 * tol])[0] > 0


def _first_sign_change(root):
    """rpb_default's affine state matrices, its scan speeds and abscissae, the index of the
    first unstable scan speed, and the speed tolerance."""
    _, system, rng, tol, pts = _setup(root, CONFIGS[0])
    A0, A1 = system.affine_state_matrices()
    v = np.linspace(*rng, pts)
    g = spectral_abscissa(system, v)
    return A0, A1, v, g, int(np.nonzero(g > 0)[0][0]), tol


def test_eigenvalue_derivative_is_that_of_finite_differences(root):
    A0, A1, v, g, i, tol = _first_sign_change(root)
    c = newton_crossing(A0, A1, (v[i - 1], v[i]), (g[i - 1], g[i]), tol, _relevant)
    lam = c.eigenvalue
    # the vectors are the eigenvalue's: A x = lambda x
    A = A0 + A1 / c.speed
    assert np.linalg.norm(A @ c.vector - lam * c.vector) < 1e-9 * np.linalg.norm(A)
    h = 1e-4
    ev = [np.linalg.eigvals(A0 + A1 / (c.speed + d)) for d in (-h, h)]
    pick = [e[np.argmin(np.abs(e - lam))] for e in ev]
    fd = (pick[1] - pick[0]) / (2 * h)
    assert abs(c.derivative - fd) < 1e-5 * abs(fd)


def test_without_newton_convergence_brent_takes_over(root):
    _, system, rng, tol, pts = _setup(root, CONFIGS[0])
    A0, A1 = system.affine_state_matrices()
    v = np.linspace(*rng, pts)
    g = spectral_abscissa(system, v)
    i = int(np.nonzero(g > 0)[0][0])
    bracket, gb = (v[i - 1], v[i]), (g[i - 1], g[i])
    assert newton_crossing(A0, A1, bracket, gb, tol, _relevant, max_iter=1) is None
    assert newton_crossing(A0, A1, bracket[::-1], gb, tol, _relevant) is None  # not a bracket
    v_fallback, _, calls = first_crossing(
        lambda s: spectral_abscissa(system, s),
        rng,
        tol=tol,
        bracket_points=pts,
        refine=lambda b, g: None,
    )
    v_newton = critical_speed(system, rng, tol=tol, bracket_points=pts).speed
    assert calls > pts and abs(v_fallback - v_newton) <= tol


RANDOM_PARAMETERS = (
    "primary.long_stiffness",
    "primary.lat_stiffness",
    "primary.long_damping",
    "secondary.lat_stiffness",
    "secondary.lat_damping",
    "secondary.yaw_stiffness",
    "yaw_damper.damping",
    "yaw_damper.series_stiffness",
    "frame.mass",
    "wheel_rail.conicity",
)


@pytest.mark.parametrize("name", CONFIGS)
def test_strided_scan_agrees_with_the_full_scan_over_random_designs(root, name):
    """The scan that evaluates about every third speed first finds the full scan's bracket (or
    the same verdict for a range that brackets nothing) and the crossing within the
    tolerance, over random designs (parameters scaled by 0.3-3, log-uniform)."""
    _, system, rng, tol, pts = _setup(root, name)
    gen = np.random.default_rng(11)
    outcomes = {"crossing": 0, "stable": 0, "unstable": 0}
    fewer = 0
    for _ in range(200):
        scale = np.exp(gen.uniform(np.log(0.3), np.log(3.0), len(RANDOM_PARAMETERS)))
        values = {k: system.value(k) * f for k, f in zip(RANDOM_PARAMETERS, scale, strict=True)}
        sys_i = system.with_values(values)
        res = []
        for stride in (1, 3):
            try:
                res.append(critical_speed(sys_i, rng, tol=tol, bracket_points=pts, stride=stride))
            except SpeedRangeError as exc:
                res.append(exc.stable)
        full, strided = res
        if isinstance(full, bool):
            assert strided is full
            outcomes["stable" if full else "unstable"] += 1
            continue
        assert strided.bracket == full.bracket
        assert abs(strided.speed - full.speed) <= tol
        assert strided.mode.kind == full.mode.kind
        fewer += strided.evaluations < full.evaluations
        outcomes["crossing"] += 1
    assert outcomes["crossing"] >= 100 and fewer >= outcomes["crossing"] // 2, outcomes


@pytest.mark.parametrize("name", CONFIGS)
def test_batched_critical_speeds_are_the_single_ones(root, name):
    """critical_speed_batch over random designs (one batched eigenvalue call per pass) against
    critical_speed design by design: the same verdicts and brackets, the same mode, the
    crossing to far below the tolerance."""
    from rpb_opt.analysis.stability import critical_speed_batch

    _, system, rng, tol, pts = _setup(root, name)
    gen = np.random.default_rng(23)
    systems = []
    for _ in range(120):
        scale = np.exp(gen.uniform(np.log(0.3), np.log(3.0), len(RANDOM_PARAMETERS)))
        values = {k: system.value(k) * f for k, f in zip(RANDOM_PARAMETERS, scale, strict=True)}
        systems.append(system.with_values(values))
    batch = critical_speed_batch(systems, rng, tol=tol, bracket_points=pts)
    kinds = set()
    for sys_i, got in zip(systems, batch, strict=True):
        try:
            ref = critical_speed(sys_i, rng, tol=tol, bracket_points=pts)
        except SpeedRangeError as exc:
            assert isinstance(got, SpeedRangeError) and got.stable is exc.stable
            assert str(got) == str(exc)
            kinds.add("stable" if exc.stable else "unstable")
            continue
        assert got.bracket == ref.bracket
        assert abs(got.speed - ref.speed) <= 1e-6 * tol
        assert got.mode.kind == ref.mode.kind
        assert abs(got.mode.eigenvalue - ref.mode.eigenvalue) <= 1e-6 * abs(ref.mode.eigenvalue)
        kinds.add("crossing")
    assert "crossing" in kinds and len(kinds) >= 2, kinds
    assert critical_speed_batch([], rng, tol=tol) == []
    # designs of different state counts (a yaw damper removed: its Maxwell states dropped)
    mixed = [system, system.with_values({"yaw_damper.damping": 0.0}), system]
    assert len({s.affine_state_matrices()[0].shape for s in mixed}) == 2
    batch = critical_speed_batch(mixed, rng, tol=tol, bracket_points=pts)
    for sys_i, got in zip(mixed, batch, strict=True):
        try:
            ref = critical_speed(sys_i, rng, tol=tol, bracket_points=pts)
        except SpeedRangeError as exc:
            assert isinstance(got, SpeedRangeError) and got.stable is exc.stable
            continue
        assert abs(got.speed - ref.speed) < 1e-9


def test_batched_newton_is_the_single_one(root):
    from rpb_opt.analysis.crossing import newton_crossings

    A0, A1, v, g, i, tol = _first_sign_change(root)
    one = newton_crossing(A0, A1, (v[i - 1], v[i]), (g[i - 1], g[i]), tol, _relevant)
    both = newton_crossings(
        np.stack([A0, A0]),
        np.stack([A1, A1]),
        [(v[i - 1], v[i]), (v[i], v[i - 1])],  # the second is not a bracket
        [(g[i - 1], g[i]), (g[i - 1], g[i])],
        tol,
        _relevant,
    )
    assert both[1] is None
    assert abs(both[0].speed - one.speed) < 1e-9 and both[0].evaluations == one.evaluations
