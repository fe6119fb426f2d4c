"""Time simulation: the compiled state recursion and the block recursion against
scipy.signal.dlsim on the same system and input, in the same run.

    python benchmarks/bench_timesim.py [DURATION_S]

Systems: the sampled DSS loop of the rig (case 1, excitation filter in series, sensor
noise), the sampled RTRI hybrid loop of the rig (case 2) and the DSS-controlled RPB at
50 km/h with its roller excitation. Each figure is the best of a few repeats (dlsim's of
3), as wall time and as CPU seconds of this process, each with its ratio to dlsim's in the
same unit. The compiled kernel runs alone ("1 thread") and with a second thread faulting
the output's pages in ("2 threads"); CPU seconds add both threads' time, so for it only the
wall time says how long the caller waits (and it needs a second core free: the load
average is printed). BLAS is held to one thread, so dlsim and the block recursion use one
core.
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"  # one core, for a per-core figure

import ctypes  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.signal  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rpb_opt.analysis import timesim as T  # noqa: E402
from rpb_opt.analysis.excitation import excitation_filter, white_noise  # noqa: E402
from rpb_opt.analysis.rig import build_loops  # noqa: E402
from rpb_opt.analysis.rpb import rpb_loops  # noqa: E402
from rpb_opt.analysis.timesim import (  # noqa: E402
    _auto_threads,
    _outputs_pattern,
    _quotient,
    simulate_discrete,
)
from rpb_opt.analysis.variance import series_input  # noqa: E402
from rpb_opt.config.rig import load_rig_config  # noqa: E402
from rpb_opt.config.rpb import load_rpb_config  # noqa: E402
from rpb_opt.controllers.hybrid import design_hybrid, sampled_hybrid_loop  # noqa: E402
from rpb_opt.families.rpb import roller_excitation, rpb_setup  # noqa: E402
from rpb_opt.models.rpb import TRACK_INPUTS  # noqa: E402


def _timed(fn) -> tuple[float, float, np.ndarray]:
    """Wall and CPU seconds of one call, and its result."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


def systems(duration_s: float):
    cfg = load_rig_config(ROOT / "configs/rig/actlab_case1.yaml")
    c, s = cfg.controller, cfg.simulation
    dt = 1.0 / s.sample_rate_hz
    p, q = cfg.design_params(), cfg.plant_params()
    loops = build_loops(
        p,
        q if q != p else None,
        c.poles,
        c.numerical_realisation,
        c.feedforward_states,
        dt,
        s.delay_samples,
    )
    ex = s.excitation
    filt = excitation_filter(ex.band_hz, ex.filter_order, ex.rms_velocity, dt)
    aug = series_input(filt, loops.sampled, "r_dot")
    n = int(round(duration_s * s.sample_rate_hz))
    w = white_noise(n, len(aug.inputs), ex.seed)
    w[:, 1:3] *= s.noise.displacement_std
    w[:, 3:] *= s.noise.force_std
    yield "rig DSS loop (case 1)", aug, w

    cfg2 = load_rig_config(ROOT / "configs/rig/actlab_case2.yaml")
    p2 = cfg2.design_params()
    l2 = build_loops(p2, None, c.poles, c.numerical_realisation, c.feedforward_states, dt, 1)
    hs = series_input(
        filt, sampled_hybrid_loop(l2.plant, design_hybrid(l2.design, 20.0), dt, 1), "r_dot"
    )
    yield "rig hybrid loop (case 2)", hs, white_noise(n, len(hs.inputs), ex.seed)

    rcfg = load_rpb_config(ROOT / "configs/rpb/rpb_50kmh.yaml")
    setup = rpb_setup(rcfg)
    V = rcfg.speed_kmh / 3.6
    L = rpb_loops(setup, V)
    exc = roller_excitation(rcfg, V, setup.design.value("frame.half_wheelbase"))
    ra = series_input(exc, L.sampled, list(TRACK_INPUTS))
    nr = int(round(duration_s * rcfg.simulation.sample_rate_hz))
    wr = white_noise(nr, len(ra.inputs), 1)
    wr[:, 1:] *= 1e-3
    yield "RPB DSS loop (50 km/h)", ra, wr


def _output_floor(N: int, p: int) -> np.ndarray:
    """What any method returning a fresh (N, p) record pays: allocating and writing it."""
    Y = np.empty((N, p))
    Y.fill(1.0)
    return Y


def _recursion_floors(A, B, C, D, u, x0):
    """The default kernel's source with its outputs stored at the last sample only (what is
    left is the state recursion, "recursion alone") and, further, with each step's state
    read from and written to a ring of 16 states that no step writes for the next ("steps
    independent": the same instructions without the dependence between the steps, so the
    rate at which this machine issues them). Returns the two calls, or None."""
    Aq, Bq, Cq, xq = _quotient(A, B, C, x0)
    n, m, p = Aq.shape[0], Bq.shape[1], Cq.shape[0]
    fac = T._factor_columns(Aq, 8 if T._avx512() else 4)
    Ar, U, V = (Aq, np.zeros((n, 0)), np.zeros((0, n))) if fac is None else fac
    masks = np.concatenate([(M != 0).ravel() for M in (Ar, Bq, Cq, D, U, V)]).tobytes()
    key = (n, m, p, masks, T._avx512(), U.shape[1])
    plan = T._kernel_plan(*key)
    if plan is None:
        return None
    _, _, o, gathers, iV = plan
    order, W, plans = T._kernel_cover(*key)
    src = T._kernel_source(plans, n, m, p, W)
    outs = "\n".join(T._store_lines(f"Y + t * {p}", "yn", p, W))
    last = "\n".join(T._store_lines("Y", "yn", p, W))
    if src.count(outs) != 1:
        raise RuntimeError("the kernel's output stores changed: update _recursion_floors")
    alone = src.replace(outs, f"        if (t == N - 1) {{\n{last}\n        }}")
    S = (-(-n // W) + 2) * W
    state = "\n".join(T._store_lines("x", "xn", n, W))
    head = f"        const double *restrict ut = u + t * {m};"
    decl = f"    double *x = xb + {W};"
    if not alone.count(state) == alone.count(head) == alone.count(decl) == 2:
        raise RuntimeError("the kernel's state stores changed: update _recursion_floors")
    # the barrier: the compiler may not assume the ring's (zero) contents
    indep = (
        alone.replace(state, "\n".join(T._store_lines(f"xsink + (t & 15) * {S}", "xn", n, W)))
        .replace(
            head,
            f"{head}\n        x = xsrc + (t & 15) * {S} + {W};\n"
            '        __asm__ volatile("" : : "r"(x) : "memory");',
        )
        .replace(decl, f"{decl}\n    static double xsink[16 * {S}], xsrc[16 * {S}];")
    )
    mats = (Ar[np.ix_(o, o)], Bq[o], Cq[:, o], D, U[o])
    vecs = [T._vectors(M, g) for M, g in zip(mats, gathers, strict=True)]
    vs = V[:, o][iV[:, 0], iV[:, 1]] if iV.size else np.zeros(1)
    args = (np.ascontiguousarray(vs), np.ascontiguousarray(u), np.ascontiguousarray(xq[o]))
    calls = []
    for label, source in (("alone", alone), ("indep", indep)):
        lib = T.build_library(f"timesim-floor-{label}-{n}-{m}-{p}", source, [], T._CFLAGS_KERNEL)
        if lib is None:
            raise RuntimeError(f"the {label} variant of the kernel did not build")
        fn = lib.rpb_simulate
        dbl = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
        fn.argtypes = [ctypes.c_long, *[dbl] * 9]
        fn.restype = None
        Y = np.empty((1, p))  # the one sample stored

        def call(fn=fn, Y=Y):
            fn(u.shape[0], *vecs, *args, Y)
            return Y

        calls.append(call)
    # what they compute: the default kernel's last output, and D u (a state that stays 0)
    full = simulate_discrete(A, B, C, D, u, x0, method="c", threads=1)
    if not np.array_equal(calls[0]()[0], full[-1]) or not np.allclose(
        calls[1]()[0], D @ u[-1], rtol=1e-12, atol=0
    ):
        raise RuntimeError("a variant of the kernel computes something else")
    return calls


def bench_one(name: str, sys_, u: np.ndarray) -> None:
    A, B, C, D = sys_.A, sys_.B, sys_.C, sys_.D
    x0 = np.zeros(sys_.n)
    for threads in (1, 2):  # build the kernels once (cached on disk)
        simulate_discrete(A, B, C, D, u[:10], threads=threads)
    _outputs_pattern(A, B, C, D, u[:10], x0)
    w_ref, c_ref = np.inf, np.inf
    for _ in range(3):  # dlsim's own time varies by 1.5x between runs: its best, as for the rest
        w, c, y_ref = _timed(lambda: scipy.signal.dlsim((A, B, C, D, sys_.dt), u)[1])
        w_ref, c_ref = min(w_ref, w), min(c_ref, c)
    scale = np.abs(y_ref).max(axis=0)
    scale[scale == 0] = 1.0
    Aq = _quotient(A, B, C, x0)[0]
    auto = _auto_threads(Aq.shape[0], u.shape[0] * C.shape[0] * 8)
    print(f"{name}: {sys_.n} states, {u.shape[1]} inputs, {C.shape[0]} outputs, {len(u)} samples")
    print(f"  {'scipy.signal.dlsim':22s} : wall {1e3 * w_ref:7.1f} ms, CPU {1e3 * c_ref:7.1f} ms")
    runs = {
        "c, 1 thread": lambda: simulate_discrete(A, B, C, D, u, method="c", threads=1),
        "c, 2 threads": lambda: simulate_discrete(A, B, C, D, u, method="c", threads=2),
        "c, not lumped": lambda: _outputs_pattern(A, B, C, D, u, x0),
        "blocks": lambda: simulate_discrete(A, B, C, D, u, method="blocks"),
        "output floor": lambda: _output_floor(len(u), C.shape[0]),
    }
    if Aq.shape == A.shape:
        del runs["c, not lumped"]
    floors = _recursion_floors(A, B, C, D, u, x0)
    if floors is not None:
        runs["recursion alone"], runs["steps independent"] = floors
    best = {key: [np.inf, np.inf] for key in runs}
    outs = {}
    for _ in range(7):  # alternately: the machine's load changes between repeats
        for key, fn in runs.items():
            w, c, outs[key] = _timed(fn)
            best[key] = [min(best[key][0], w), min(best[key][1], c)]
    for key, (w, c) in best.items():
        err = (
            ""
            if key in ("output floor", "recursion alone", "steps independent")
            else f", max rel. diff {np.max(np.abs(outs[key] - y_ref) / scale):.1e}"
        )
        print(f"  {key:22s} : wall {1e3 * w:7.1f} ms, {w_ref / w:6.1f} x dlsim; "
              f"CPU {1e3 * c:7.1f} ms, {c_ref / c:6.1f} x dlsim{err}")  # fmt: skip
    print(f"  simulate_discrete (default) takes {auto} thread{'s' if auto > 1 else ''}; "
          f"100x would need {w_ref * 10:.1f} ms wall")  # fmt: skip
    if Aq.shape != A.shape:
        print(f"  lumped: {A.shape[0]} -> {Aq.shape[0]} states, {np.count_nonzero(A)} -> "
              f"{np.count_nonzero(Aq)} nonzeros of A")  # fmt: skip


def main(duration_s: float = 60.0) -> None:
    print(f"record {duration_s:g} s; best of repeats; load average {os.getloadavg()}")
    for name, sys_, u in systems(duration_s):
        bench_one(name, sys_, u)


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 60.0)
