"""Robust k_e synthesis (ACTLab rig, default box): the H2 method against the minimum-norm
method, and Clarabel against SCS.

Run: ``python benchmarks/bench_robust.py [--case 1] [--repeat 5] [--h2-only] [--sdp-only]
[--rpb]``, or
``--against REV``: only the command ``rpb-opt robust synth`` (imports included) from this tree
and from revision REV (git archive) alternately in fresh interpreters, with the ratio of the
best times and the largest difference of the printed numbers.
Single-threaded BLAS (set before numpy is imported) so that the times are one-core times;
the load average is printed at the start and the end (a shared machine: the ratios, both
measured in this run, are the figures to compare). Prints, for the H2 synthesis: its time
with the sequential-QP step (Lagrangian curvature) against the prox-linear step it replaced
(rtol 1e-3) and against the minimum-norm synthesis, the convex step's wall time against
Clarabel's own time, the certified bound against the true worst case over the vertices and
over 1000 Monte Carlo plants, the worst-case u-noise RMS of the gains, the gains at
displacement noise 1e-6 and 1e-4 m, and ``rpb-opt robust synth`` in-process (synthesis,
certificates, analyses, Monte Carlo with the J2 time simulations) next to the import time
of the command. Then, per solver, the repeated error-dynamics SDP (cvxpy Parameter: built
once; wall against the solver's own time) and the minimum-norm synthesis, with the
SCS/Clarabel ratios. ``--rpb``: the H2 synthesis of the 6-line RPB
(configs/rpb/rpb_50kmh.yaml) against the prox-linear step.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rpb_opt.config.robust import load_robust_config  # noqa: E402
from rpb_opt.synthesis import h2 as H  # noqa: E402
from rpb_opt.synthesis import lmi  # noqa: E402
from rpb_opt.synthesis import robust as R  # noqa: E402


def _load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def bench_h2(case: int) -> None:
    """The H2 synthesis and its checks on one case."""
    path = ROOT / "configs" / "robust" / f"actlab_case{case}.yaml"
    cfg = load_robust_config(path)
    inp, info = R.inputs_from_config(cfg)
    spec = R.spec_from_config(cfg)
    t0 = time.perf_counter()
    mn = R.synthesise(inp, spec, info)
    t_mn = time.perf_counter() - t0
    t0 = time.perf_counter()
    old = H.synthesise_h2(inp, spec, info, H.H2Spec(spec.noise_weight, spec.accuracy_weight,
                                                    newton=False, rtol=1e-3))  # fmt: skip
    t_old = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = H.synthesise_h2(inp, spec, info)
    t_h2 = time.perf_counter() - t0
    steps = [r for r in res.iterations if "wall_s" in r]
    n_old = len([r for r in old.iterations if "wall_s" in r])
    wall = sum(r["wall_s"] for r in steps)
    solver = sum(r["solver_time_s"] for r in steps)
    print(f"\ncase {case}: H2 synthesis (weights {res.weights}) success {res.success}, "
          f"{len(steps)} convex steps, {t_h2:.2f} s; prox-linear steps (rtol 1e-3) {n_old} "
          f"steps, {t_old:.2f} s (ratio new/old {t_h2 / t_old:.2f}); worst-vertex cost "
          f"{res.worst_cost:.6e} vs {old.worst_cost:.6e} (new/old "
          f"{res.worst_cost / old.worst_cost:.4f}); minimum-norm synthesis {t_mn:.2f} s "
          f"(ratio H2/min-norm {t_h2 / t_mn:.2f})")  # fmt: skip
    if steps:
        w, c = 1e3 * wall / len(steps), 1e3 * solver / len(steps)
        print(f"  convex step: wall {w:.2f} ms, Clarabel {c:.2f} ms per step (ratio {w / c:.2f})")
    st = H.setting(inp, spec)
    L = st.loops(res.weights).subset(np.arange(st.nV))
    true_v = H.h2_costs(L, res.k_e)
    print(f"  k_e = {np.array2string(res.k_e, precision=4)}")
    print(
        f"  worst-vertex cost: certified bound {res.bound:.6e}, true {true_v.max():.6e} "
        f"(bound/true {res.bound / true_v.max():.8f}); start gain {res.start_cost:.6e}"
    )
    # Monte Carlo: the same cost at 1000 interior plants, stability
    C = inp.box.sample_coords(1000, cfg.monte_carlo.seed)
    aff = R.affine_loops(inp.family, inp.box.params(C))
    fl = H.factor_loop(aff.sampled, aff.m)
    Lm = H.h2_loops(fl, aff.sampled.inputs, aff.sampled.outputs, inp.noise, inp.excitation,
                    res.weights, aff.m)  # fmt: skip
    mc = H.h2_costs(Lm, res.k_e)
    ac, rs = aff.margins(res.k_e)
    print(
        f"  Monte Carlo (1000 plants): stable {np.mean((ac < 0) & (rs < 1)):.3f}, worst cost "
        f"{mc.max():.6e} (vertex bound / MC worst {res.bound / mc.max():.4f})"
    )
    for name, K in (("H2", res.k_e), ("H2 prox-linear", old.k_e), ("minimum-norm", mn.k_e),
                    ("paper", inp.family.pole_placement_gain())):  # fmt: skip
        pt = H.gain_point(st, K)
        print(
            f"  {name:14s} worst u-noise RMS {pt['u_noise_rms_worst']:.3e} m, worst e RMS "
            f"{pt['e_rms_worst']:.3e} m, unstable vertices {pt['n_unstable_vertices']}"
        )
    for sz in (1e-6, 1e-4):
        c2 = load_robust_config(path, [f"noise.displacement_std={sz}"])
        i2, f2 = R.inputs_from_config(c2)
        r2 = H.synthesise_h2(i2, R.spec_from_config(c2), f2)
        print(
            f"  sigma_z = {sz:g} m: success {r2.success}, k_e = "
            f"{np.array2string(r2.k_e, precision=4)}, |k_e|_F {np.linalg.norm(r2.k_e):.4f}"
        )
    bench_cli(path)


def bench_cli(path: Path) -> None:
    """``rpb-opt robust synth CONFIG`` in-process (all of it, J2 simulations included),
    and the import time of the command in a fresh interpreter."""
    import contextlib
    import io
    import subprocess

    import cli

    code = "import time; t = time.perf_counter(); import cli; " \
           "from rpb_opt.commands import robust; import rpb_opt.synthesis.h2; " \
           "print(time.perf_counter() - t)"  # fmt: skip
    t_imp = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 cwd=ROOT, check=True).stdout)  # fmt: skip
    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["robust", "synth", str(path), "--json"])
    t_cli = time.perf_counter() - t0
    import json

    out = json.loads(buf.getvalue())
    c = out["config"]
    print(
        f"  rpb-opt robust synth {path.name}: exit {rc}, {t_cli:.2f} s in-process (synthesis "
        f"with certificates {out['synthesis_time_s']:.2f} s; the rest: 2 analyses over "
        f"{c['box']['n_vertices']} vertices + {c['monte_carlo']['samples']} plants, which are "
        f"the Monte Carlo plants, and {c['monte_carlo']['time_simulations']} J2 time "
        f"simulations per gain) + {t_imp:.2f} s imports = {t_cli + t_imp:.2f} s; {_load()}"
    )


def _tree(rev: str, dest: Path) -> Path:
    """The source tree of revision ``rev`` (git archive), to run as the baseline."""
    import subprocess

    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True,
                         check=True).stdout  # fmt: skip
    dest.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True)
    return dest


def _run_cli(tree: Path, argv: list[str]) -> tuple[float, float, dict]:
    """Wall and CPU seconds (user + system of the child) of ``cli.py ARGV --json`` from
    ``tree`` in a fresh interpreter (imports included), and its JSON."""
    import json
    import resource
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(tree)}
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, str(tree / "cli.py"), *argv, "--json"], env=env,
                         cwd=tree, capture_output=True, text=True, check=False)  # fmt: skip
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode not in (0, 1):
        raise RuntimeError(out.stderr)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, cpu, json.loads(out.stdout)


def _max_rel_diff(a, b, path: str = "") -> tuple[float, str]:
    """Largest relative difference between the numbers of two JSON results (timing fields
    and the time estimate left out)."""
    if isinstance(a, dict):
        worst = (0.0, "")
        for k in a:
            if k == "time_estimate" or "time" in k or k.endswith("wall_s") or k not in b:
                continue
            worst = max(worst, _max_rel_diff(a[k], b[k], f"{path}/{k}"))
        return worst
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return max((_max_rel_diff(x, y, f"{path}[{i}]") for i, (x, y) in
                    enumerate(zip(a, b, strict=True))), default=(0.0, ""))  # fmt: skip
    num = (int, float)
    if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool):
        if a == b or (np.isnan(a) and np.isnan(b)):
            return 0.0, path
        return abs(a - b) / max(abs(a), abs(b)), path
    return (0.0, path) if a == b else (float("inf"), path)


def bench_cli_against(rev: str, repeat: int, case: int = 1) -> None:
    """``rpb-opt robust synth configs/robust/actlab_case{case}.yaml`` from this tree and from
    revision ``rev`` (git archive), alternately, each in a fresh interpreter (imports, the
    synthesis with its certificates, both analyses, Monte Carlo and J2 simulations): best
    wall and CPU time of ``repeat`` runs each, their ratio, and the largest relative
    difference of the printed numbers."""
    import tempfile

    argv = ["robust", "synth", f"configs/robust/actlab_case{case}.yaml"]
    with tempfile.TemporaryDirectory() as tmp:
        base = _tree(rev, Path(tmp) / "base")
        runs: dict[str, list[tuple[float, float]]] = {"this": [], rev: []}
        outs = {}
        for _ in range(repeat):
            for name, tree in (("this", ROOT), (rev, base)):
                wall, cpu, out = _run_cli(tree, argv)
                runs[name].append((wall, cpu))
                outs[name] = out
    best = {k: (min(w for w, _ in v), min(c for _, c in v)) for k, v in runs.items()}
    d, where = _max_rel_diff(outs[rev], outs["this"])
    print(f"\nrpb-opt {' '.join(argv)} (fresh interpreter, best of {repeat}, alternately):")
    for k, (w, c) in best.items():
        print(f"  {k:10s} wall {w:6.2f} s  CPU {c:6.2f} s")
    print(f"  ratio this/{rev}: wall {best['this'][0] / best[rev][0]:.2f}, CPU "
          f"{best['this'][1] / best[rev][1]:.2f}; largest relative difference of the printed "
          f"numbers {d:.2e} ({where if d else '-'}); {_load()}")  # fmt: skip


def bench_rpb() -> None:
    from rpb_opt.analysis.rpb import robust_rpb
    from rpb_opt.config.rpb import load_rpb_config

    cfg = load_rpb_config(ROOT / "configs" / "rpb" / "rpb_50kmh.yaml")
    times = {}
    for method in ("min_norm", "h2"):
        t0 = time.perf_counter()
        out = robust_rpb(cfg, method=method)
        syn = out["synthesis"]
        times[method] = syn["time_s"]
        pt = out.get("robust", {}).get("noise_rms_worst_stable", {})
        big = lambda x: float("nan") if x is None else float(np.max(x))  # noqa: E731
        print(f"\nRPB {method}: success {syn['success']}, {time.perf_counter() - t0:.1f} s "
              f"(synthesis {syn['time_s']:.1f} s, {len(syn.get('iterations', [])) - 1} steps), "
              f"worst u-noise RMS {big(pt.get('u')):.3e} m, "
              f"worst e RMS (excitation) {big(pt.get('e_excitation')):.3e} m, critical speed "
              f"{out.get('critical_speed_kmh')}")  # fmt: skip
        pp = out["pole_placement"]["noise_rms_worst_stable"]
        print(
            f"  pole placement: worst u-noise RMS {big(pp.get('u')):.3e} m, "
            f"stable {out['pole_placement']['worst_case']['stable']}"
        )
    # the same H2 synthesis with the prox-linear step it replaced
    from rpb_opt.analysis import rpb as A

    orig = A.synthesise_h2
    A.synthesise_h2 = lambda inp, spec, info: orig(  # noqa: E731
        inp, spec, info, H.H2Spec(spec.noise_weight, spec.accuracy_weight, newton=False,
                                  rtol=1e-3))  # fmt: skip
    try:
        syn = robust_rpb(cfg, method="h2")["synthesis"]
    finally:
        A.synthesise_h2 = orig
    print(f"  RPB h2 prox-linear (rtol 1e-3): {syn['time_s']:.1f} s, "
          f"{len(syn.get('iterations', [])) - 1} steps, worst cost {syn['worst_cost']:.4e}; "
          f"ratio new/prox-linear {times['h2'] / syn['time_s']:.2f}; {_load()}")  # fmt: skip


def bench_sdp(inp, spec, solver: str, alpha: float, repeat: int) -> dict:
    spec = R.SynthesisSpec(**{**spec.__dict__, "solver": solver})
    sf, Mv = R.error_lmi(inp.family, inp.box, spec)
    times, res, cv, so = [], None, [], []
    t0 = time.perf_counter()
    sf.solve(0.5 * alpha)  # the first solve compiles the problem (cvxpy Parameter: once)
    first = time.perf_counter() - t0
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = sf.solve(alpha)
        times.append(time.perf_counter() - t0)
        if res.info:
            cv.append(res.info.wall_time_s)
            so.append(res.info.solve_time_s)
    assert res is not None
    return {
        "solver": solver,
        "vertices": len(Mv),
        "first_s": first,
        "wall_s": statistics.median(times),
        "solve_wall_s": statistics.median(cv) if cv else float("nan"),
        "solver_s": statistics.median(so) if so else float("nan"),
        "status": res.certificate.status,
        "certified": res.ok,
        "gain_bound": res.gain_bound,
        "k_e_norm": float(np.linalg.norm(res.K)) if res.K is not None else float("nan"),
    }


def bench_synth(inp, info, spec, solver: str) -> dict:
    spec = R.SynthesisSpec(**{**spec.__dict__, "solver": solver})
    t0 = time.perf_counter()
    res = R.synthesise(inp, spec, info)
    wall = time.perf_counter() - t0
    return {
        "solver": solver,
        "wall_s": wall,
        "success": res.success,
        "decay_rate": res.alpha,
        "k_e_norm": float(np.linalg.norm(res.k_e)) if res.k_e is not None else float("nan"),
        "lmi_solves": len(res.candidates),
        "min_margin": res.certificate.min_margin if res.certificate else float("nan"),
    }


def bench_full_loop(inp, K: np.ndarray, n_vertices: int, solver: str) -> dict:
    """Quadratic stability of the full continuous loop at n vertices (one common Lyapunov
    matrix, 18 x 18 LMIs): a larger SDP than the error-dynamics one."""
    V = inp.box.vertex_params()
    V = V[:: max(1, V.shape[0] // n_vertices)][:n_vertices]
    cont, _ = inp.family.loops(K, V, sampled=False)
    T = lmi.balance(cont.A[0])
    Ti = np.linalg.inv(T)
    As = [Ti @ A @ T for A in cont.A]
    t0 = time.perf_counter()
    r = lmi.common_lyapunov(As, [lmi.Region.halfplane(0.0)], solver=solver)
    return {
        "solver": solver,
        "wall_s": time.perf_counter() - t0,
        "solver_s": r.certificate.solve_time_s,
        "status": r.certificate.status,
        "certified": r.certificate.ok,
        "margin": r.certificate.min_margin,
        "n": cont.A.shape[-1],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", type=int, default=1, choices=(1, 2, 3))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--alpha", type=float, default=1000.0, help="decay rate of the SDP (1/s)")
    ap.add_argument(
        "--full-loop-vertices",
        type=int,
        default=4,
        help="vertices of the full-loop Lyapunov SDP (0: skip; SCS needs about 1 min at 16)",
    )
    ap.add_argument("--h2-only", action="store_true", help="only the H2 part")
    ap.add_argument(
        "--sdp-only",
        action="store_true",
        help="only the repeated error-dynamics SDP (wall against the solver's own time)",
    )
    ap.add_argument("--rpb", action="store_true", help="also the RPB (6 lines)")
    ap.add_argument(
        "--against",
        metavar="REV",
        help="only `robust synth` as a command, against revision REV (git archive), "
        "alternately in fresh interpreters",
    )
    args = ap.parse_args()
    print(f"start: {_load()} ({os.cpu_count()} cores)")
    if args.against:
        bench_cli_against(args.against, args.repeat, args.case)
        print(f"end: {_load()}")
        return 0
    if not args.sdp_only:
        bench_h2(args.case)
    if args.rpb:
        bench_rpb()
    if args.h2_only:
        return 0
    cfg = load_robust_config(ROOT / "configs" / "robust" / f"actlab_case{args.case}.yaml")
    inp, info = R.inputs_from_config(cfg)
    spec = R.spec_from_config(cfg)
    print(
        f"case {args.case}: box of {inp.box.dim} parameters, {inp.box.n_vertices} vertices, "
        f"{spec.check_samples} interior check plants, 1 BLAS thread"
    )
    sdp = {s: bench_sdp(inp, spec, s, args.alpha, args.repeat) for s in ("clarabel", "scs")}
    nv_err = sdp["clarabel"]["vertices"]
    print(
        f"\nerror-dynamics SDP at decay rate {args.alpha:g} 1/s "
        f"({nv_err} distinct error-model vertices), median of {args.repeat}:"
    )
    for r in sdp.values():
        print(
            f"  {r['solver']:9s} wall {r['wall_s'] * 1e3:8.1f} ms (with the numpy checks; "
            f"first solve {r['first_s'] * 1e3:.1f} ms)  cvxpy solve {r['solve_wall_s'] * 1e3:7.2f} "
            f"ms  solver {r['solver_s'] * 1e3:7.2f} ms (repeated solve / solver "
            f"{r['solve_wall_s'] / r['solver_s']:.2f})  status {r['status']:19s} "
            f"certified {r['certified']!s:5s}  gain bound {r['gain_bound']:.8g}"
        )
    c, s = sdp["clarabel"], sdp["scs"]
    print(
        f"  ratio SCS/Clarabel: wall {s['wall_s'] / c['wall_s']:.2f}, "
        f"solver {s['solver_s'] / c['solver_s']:.2f}, "
        f"gain bound rel. diff {abs(s['gain_bound'] / c['gain_bound'] - 1):.2e}"
    )
    if args.sdp_only:
        print(f"end: {_load()}")
        return 0
    syn = {s: bench_synth(inp, info, spec, s) for s in ("clarabel", "scs")}
    print("\nwhole synthesis (error LMI per decay rate + full-loop acceptance + certificate):")
    for r in syn.values():
        print(
            f"  {r['solver']:9s} wall {r['wall_s']:7.2f} s  success {r['success']!s:5s}  "
            f"decay rate {r['decay_rate'] or float('nan'):9.2f} 1/s  "
            f"|k_e| {r['k_e_norm']:.4f}  LMI solves {r['lmi_solves']}"
        )
    c, s = syn["clarabel"], syn["scs"]
    print(f"  ratio SCS/Clarabel: wall {s['wall_s'] / c['wall_s']:.2f}")
    nv = args.full_loop_vertices
    K = R.synthesise(inp, spec, info).k_e
    if nv and K is not None:
        fl = {s: bench_full_loop(inp, K, nv, s) for s in ("clarabel", "scs")}
        print(
            f"\nfull-loop quadratic stability at {nv} vertices ({fl['clarabel']['n']} states, "
            "common Lyapunov matrix, synthesised k_e):"
        )
        for r in fl.values():
            print(
                f"  {r['solver']:9s} wall {r['wall_s']:7.2f} s  solver {r['solver_s']:7.2f} s  "
                f"status {r['status']:19s} certified {r['certified']!s:5s}  "
                f"margin {r['margin']:.3e}"
            )
        c, s = fl["clarabel"], fl["scs"]
        print(f"  ratio SCS/Clarabel: wall {s['wall_s'] / c['wall_s']:.2f}")
    print(f"end: {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
