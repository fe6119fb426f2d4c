"""Cost of one linear critical-speed evaluation of the RPB bogie.

Compares, in the same run and at the same accuracy (the config's speed tolerance):

- the CasADi-built model (``A(V) = A0 + A1/V`` from one Function call per parameter set) with
  :func:`rpb_opt.analysis.stability.critical_speed`: the bracket scan, then Newton on the
  crossing eigenvalue (:mod:`rpb_opt.analysis.crossing`), its eigenvalue problems solved by
  the compiled solver of :mod:`rpb_opt.analysis.eigvals_small`; and the same for many
  designs at once (:func:`rpb_opt.analysis.stability.critical_speed_batch`);
- both with LAPACK instead (``numpy.linalg.eigvals``, ``dgeev``, and numpy's solves for the
  eigenvectors: ``eigvals_small.COMPILED = False``), the search as it was before the
  compiled solver;
- the eigenvalue problems of the batched search alone, by LAPACK and by the compiled solver;
- the same scan refined by Brent's method (the bracketed search without Newton), with the
  eigen-decomposition at the result for the mode shape;
- a plain numpy/scipy eigenvalue scan: the textbook equations of motion assembled in numpy at
  every speed of a grid whose step is the tolerance, ``scipy.linalg.eigvals`` at each point.

Usage: ``python benchmarks/bench_bogie.py [CONFIG ...] [--repeat N]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rpb_opt.analysis import eigvals_small  # noqa: E402
from rpb_opt.analysis.eigvals_small import AffineEigenvalues  # noqa: E402
from rpb_opt.analysis.stability import (  # noqa: E402
    KMH,
    _eig,
    critical_speed,
    critical_speed_batch,
    first_crossing,
    spectral_abscissa,
)
from rpb_opt.config.bogie import load_bogie_config  # noqa: E402
from rpb_opt.models.bogie import parameters_from_config, system_from_config  # noqa: E402


def numpy_state_matrix(v: dict[str, float], speed: float, car_free: bool) -> np.ndarray:
    """Equations of motion of the bogie written out by hand (no spin, no gravitational
    stiffness): wheelsets on primary springs, frame, car body share, Maxwell yaw dampers."""
    n = 8 if car_free else 6
    m = np.array(
        [v["wheelset.mass"], v["wheelset.yaw_inertia"]] * 2
        + [v["frame.mass"], v["frame.yaw_inertia"]]
        + ([v["car_body.mass"], v["car_body.yaw_inertia"]] if car_free else [])
    )
    r0, l0, a = v["wheelset.rolling_radius"], v["wheelset.half_gauge"], v["frame.half_wheelbase"]
    lam, f11, f22 = v["wheel_rail.conicity"], v["wheel_rail.creep.f11"], v["wheel_rail.creep.f22"]
    kpx, kpy, b1 = (
        v["primary.long_stiffness"],
        v["primary.lat_stiffness"],
        v["primary.lateral_semi_spacing"],
    )
    K, C = np.zeros((n, n)), np.zeros((n, n))
    yb, pb, yc, pc = 4, 5, 6, 7
    for y, s in ((0, 1.0), (2, -1.0)):
        p = y + 1
        C[y, y] += 2 * f22 / speed
        K[y, p] -= 2 * f22
        C[p, p] += 2 * f11 * l0**2 / speed
        K[p, y] += 2 * f11 * l0 * lam / r0
        lat = np.zeros(n)
        lat[y], lat[yb], lat[pb] = 1.0, -1.0, -s * a
        K += 2 * kpy * np.outer(lat, lat)
        C += 2 * v["primary.lat_damping"] * np.outer(lat, lat)
        yaw = np.zeros(n)
        yaw[p], yaw[pb] = 1.0, -1.0
        K += 2 * kpx * b1**2 * np.outer(yaw, yaw)
        C += 2 * v["primary.long_damping"] * b1**2 * np.outer(yaw, yaw)
    lat, yaw = np.zeros(n), np.zeros(n)
    lat[yb], yaw[pb] = 1.0, 1.0
    if car_free:
        lat[yc], yaw[pc] = -1.0, -1.0
    K += 2 * v["secondary.lat_stiffness"] * np.outer(lat, lat)
    C += v["secondary.lat_damping"] * np.outer(lat, lat)
    K += v["secondary.yaw_stiffness"] * np.outer(yaw, yaw)
    A = np.zeros((2 * n + 2, 2 * n + 2))
    A[:n, n : 2 * n] = np.eye(n)
    A[n : 2 * n, :n] = -K / m[:, None]
    A[n : 2 * n, n : 2 * n] = -C / m[:, None]
    kyd, cyd, byd = (
        v["yaw_damper.series_stiffness"],
        v["yaw_damper.damping"],
        v["yaw_damper.lateral_semi_spacing"],
    )
    for j, sgn in enumerate((1.0, -1.0)):
        grad = sgn * byd * yaw  # yaw damper deformation -+ byd (psi_c - psi_b)
        A[n : 2 * n, :n] -= kyd * np.outer(grad, grad) / m[:, None]
        A[n : 2 * n, 2 * n + j] = kyd * grad / m
        A[2 * n + j, :n] = kyd / cyd * grad
        A[2 * n + j, 2 * n + j] = -kyd / cyd
    return A


def scan_critical_speed(
    v: dict[str, float], car_free: bool, lo: float, hi: float, step: float
) -> tuple[float, int]:
    """First grid speed where max Re eig turns positive (accuracy: half a grid step)."""
    prev = lo
    count = 0
    for speed in np.arange(lo, hi + step, step):
        count += 1
        if scipy.linalg.eigvals(numpy_state_matrix(v, speed, car_free)).real.max() > 0:
            return 0.5 * (prev + speed), count
        prev = speed
    return float("nan"), count


def bench(path: Path, repeat: int) -> None:
    print(f"load average {os.getloadavg()[0]:.2f} (uptime)")
    cfg = load_bogie_config(path)
    an = cfg.analysis
    rng = (an.speed_range_kmh[0] * KMH, an.speed_range_kmh[1] * KMH)
    tol = an.speed_tolerance_kmh * KMH
    system = system_from_config(cfg)
    k0 = system.value("primary.long_stiffness")
    critical_speed(system, rng, tol=tol, bracket_points=an.bracket_points)  # warm up
    # A new parameter set each time, so the CasADi Function is evaluated every run.
    systems = [
        system.with_values({"primary.long_stiffness": k0 * (1 + 1e-9 * i)}) for i in range(repeat)
    ]

    def brent(sys_i):
        v, _, calls = first_crossing(
            lambda s: spectral_abscissa(sys_i, s), rng, tol=tol, bracket_points=an.bracket_points
        )
        _eig(sys_i, v)
        return v, calls + 1

    t_casadi = t_brent = t_full = t_batch = t_lapack = t_batch_lapack = np.inf
    for _ in range(3):  # alternate, best of three (CPU time: the machine may be shared)
        t0 = time.process_time()
        batch = critical_speed_batch(systems, rng, tol=tol, bracket_points=an.bracket_points)
        t_batch = min(t_batch, (time.process_time() - t0) / repeat)
        t0 = time.process_time()
        for sys_i in systems:
            cs = critical_speed(sys_i, rng, tol=tol, bracket_points=an.bracket_points)
        t_casadi = min(t_casadi, (time.process_time() - t0) / repeat)
        eigvals_small.COMPILED = False  # the same search with LAPACK
        try:
            t0 = time.process_time()
            batch_lapack = critical_speed_batch(
                systems, rng, tol=tol, bracket_points=an.bracket_points
            )
            t_batch_lapack = min(t_batch_lapack, (time.process_time() - t0) / repeat)
            t0 = time.process_time()
            for sys_i in systems:
                cs_lapack = critical_speed(sys_i, rng, tol=tol, bracket_points=an.bracket_points)
            t_lapack = min(t_lapack, (time.process_time() - t0) / repeat)
        finally:
            eigvals_small.COMPILED = True
        t0 = time.process_time()
        for sys_i in systems:
            cs_full = critical_speed(
                sys_i, rng, tol=tol, bracket_points=an.bracket_points, stride=1
            )
        t_full = min(t_full, (time.process_time() - t0) / repeat)
        t0 = time.process_time()
        for sys_i in systems:
            v_brent, n_brent = brent(sys_i)
        t_brent = min(t_brent, (time.process_time() - t0) / repeat)

    values = parameters_from_config(cfg)
    car_free = cfg.car_body.mode == "free"
    t0 = time.process_time()
    v_scan, n_scan = scan_critical_speed(values, car_free, rng[0], rng[1], 2 * tol)
    t_scan = time.process_time() - t0

    print(f"{cfg.name}: {len(system.state_names)} states, speed tolerance {tol:.2e} m/s")
    cb, cbl = batch[-1], batch_lapack[-1]
    ev_batch = np.mean([c.evaluations for c in batch])
    print(
        f"  single, compiled eigenvalues     : {t_casadi * 1e3:5.3f} ms per critical speed "
        f"({cs.evaluations} eigenvalue problems), V_c = {cs.speed_kmh:.4f} km/h"
    )
    print(
        f"  single, LAPACK eigenvalues       : {t_lapack * 1e3:5.3f} ms per critical speed "
        f"({cs_lapack.evaluations} eigenvalue problems), V_c = {cs_lapack.speed_kmh:.4f} km/h"
    )
    print(
        f"  ratio LAPACK / compiled, single  : {t_lapack / t_casadi:8.2f} x;"
        f" |difference| = {abs(cs_lapack.speed - cs.speed):.2e} m/s"
    )
    print(
        f"  {repeat} designs batched, compiled  : {t_batch * 1e3:5.3f} ms per critical speed "
        f"({ev_batch:.1f} eigenvalue problems), V_c = {cb.speed_kmh:.4f} km/h"
    )
    print(
        f"  {repeat} designs batched, LAPACK    : {t_batch_lapack * 1e3:5.3f} ms per critical "
        f"speed, V_c = {cbl.speed_kmh:.4f} km/h"
    )
    print(
        f"  ratio LAPACK / compiled, batched : {t_batch_lapack / t_batch:8.2f} x;"
        f" |difference| = {abs(cbl.speed - cb.speed):.2e} m/s"
    )
    print(
        f"  ratio single / batched           : {t_casadi / t_batch:8.2f} x;"
        f" |difference| = {abs(cb.speed - cs.speed):.2e} m/s"
    )
    # the eigenvalue problems of the batched search alone, each way in one call
    A0, A1 = system.affine_state_matrices()
    k = int(round(ev_batch * repeat))
    speeds = np.linspace(rng[0], rng[1], k)
    stack = A0[None] + A1[None] / speeds[:, None, None]
    solver = AffineEigenvalues(A0[None], A1[None])
    design = np.zeros(k, dtype=int)
    t_eig = t_eig_c = np.inf
    for _ in range(3):
        t0 = time.process_time()
        np.linalg.eigvals(stack)
        t_eig = min(t_eig, (time.process_time() - t0) / repeat)
        t0 = time.process_time()
        solver(design, speeds)
        t_eig_c = min(t_eig_c, (time.process_time() - t0) / repeat)
    print(
        f"  its eigenvalue problems, LAPACK  : {t_eig * 1e3:5.3f} ms per design "
        f"({1e6 * t_eig * repeat / k:.1f} us each, batched dgeev)"
    )
    print(
        f"  its eigenvalue problems, compiled: {t_eig_c * 1e3:5.3f} ms per design "
        f"({1e6 * t_eig_c * repeat / k:.1f} us each, one call); ratio {t_eig / t_eig_c:.2f} x"
    )
    print(
        f"  CasADi model + full scan + Newton: {t_full * 1e3:7.3f} ms per critical speed "
        f"({cs_full.evaluations} eigenvalue problems), V_c = {cs_full.speed_kmh:.4f} km/h"
    )
    print(
        f"  ratio full scan / coarse scan    : {t_full / t_casadi:8.2f} x;"
        f" |difference| = {abs(cs_full.speed - cs.speed):.2e} m/s"
    )
    print(
        f"  CasADi model + scan + Brent     : {t_brent * 1e3:8.3f} ms per critical speed "
        f"({n_brent} eigenvalue problems), V_c = {v_brent / KMH:.4f} km/h"
    )
    print(
        f"  ratio Brent / Newton            : {t_brent / t_casadi:8.2f} x;"
        f" |difference| = {abs(v_brent - cs.speed):.2e} m/s (tolerance {tol:.2e})"
    )
    print(
        f"  numpy model + scipy grid scan   : {t_scan * 1e3:8.1f} ms per critical speed "
        f"({n_scan} eigenvalue problems), V_c = {v_scan / KMH:.3f} km/h"
    )
    print(
        f"  ratio scan / bracketed          : {t_scan / t_casadi:8.0f} x;"
        f" |difference| = {abs(v_scan - cs.speed):.2e} m/s (tolerance {tol:.2e})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "configs",
        nargs="*",
        default=[
            str(ROOT / "configs/bogie/rpb_default.yaml"),
            str(ROOT / "configs/bogie/roller_rig.yaml"),
        ],
    )
    parser.add_argument("--repeat", type=int, default=200)
    args = parser.parse_args()
    for path in args.configs:
        bench(Path(path), args.repeat)


if __name__ == "__main__":
    main()
