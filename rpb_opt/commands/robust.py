"""``rpb-opt robust analyse CONFIG [--gain FILE]`` and ``rpb-opt robust synth CONFIG [--out FILE]``:
worst-case analysis of k_e over the uncertainty box and its robust LMI synthesis."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from rpb_opt.commands.common import (
    add_config_args,
    add_max_time_arg,
    add_require_stable_arg,
    console,
    print_json,
    stability_exit,
    time_budget,
    to_jsonable,
)
from rpb_opt.errors import ConfigError
from rpb_opt.io import atomic_write_text, check_output_file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robust", help="robust error feedback k_e: worst case, LMI synthesis")
    rs = p.add_subparsers(dest="robust_command", required=True, metavar="ACTION")
    a = rs.add_parser("analyse", help="worst case of k_e over the uncertainty box")
    add_config_args(a)
    a.add_argument("--gain", metavar="FILE", help="YAML/JSON file with k_e (e.g. from synth --out)")
    add_max_time_arg(a)
    add_require_stable_arg(a)  # the given gain (else the paper's) at every vertex and sample
    a.set_defaults(func=run_analyse)
    s = rs.add_parser("synth", help="LMI synthesis of a robust k_e, validated by Monte Carlo")
    add_config_args(s)
    s.add_argument("--out", metavar="FILE", help="write k_e and its certificate (YAML or .json)")
    s.add_argument("--no-sim", action="store_true", help="skip the J2 time simulations")
    add_max_time_arg(s)
    s.add_argument(
        "--pareto",
        type=int,
        metavar="N",
        help="N certified H2 gains from noise first to accuracy first, with a figure",
    )
    s.add_argument(
        "--compensator",
        type=float,
        metavar="POLE",
        help="also synthesise the gain behind a first-order low-pass (pole, 1/s) in the error "
        "path (default: synthesis.compensator_pole)",
    )
    s.add_argument(
        "--figure",
        metavar="PNG",
        help="figure of the Pareto front (default: <config name>_pareto.png)",
    )
    s.set_defaults(func=run_synth)


def read_gain(path: str, m: int) -> np.ndarray:
    """k_e from a YAML/JSON file: a top-level m x m list or a mapping with key ``k_e``."""
    from rpb_opt.io import load_yaml

    data = load_yaml(path, "--gain", mapping=False)
    if isinstance(data, dict):
        if "k_e" not in data:
            raise ConfigError("--gain", path, "a mapping must have the key k_e")
        data = data["k_e"]
    try:
        K = np.array(data, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError("--gain", path, f"k_e must be a {m}x{m} list of numbers") from None
    if K.shape != (m, m):
        raise ConfigError("--gain", path, f"k_e must be a {m}x{m} matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ConfigError("--gain", path, "k_e entries must be finite numbers")
    return K


def _config_view(cfg, info: dict) -> dict:
    return {
        "name": cfg.name,
        "rig": cfg.rig.name,
        "sample_rate_hz": cfg.sample_rate,
        "delay_samples": cfg.delay_samples,
        "noise": cfg.noise.model_dump(),
        "monte_carlo": cfg.monte_carlo.model_dump(),
        "box": info,
    }


def _compact(a: dict) -> dict:
    keep = ("name", "k_e", "k_e_frobenius", "nominal", "worst_case", "vertices", "samples",
            "noise_rms_worst_stable", "boundaries", "largest_stable_box",
            "largest_stable_box_limit", "drivers",
            "worst_plant_sensitivity", "time_s")  # fmt: skip
    return {k: a[k] for k in keep if k in a}


def run_analyse(args: argparse.Namespace) -> int:
    from rpb_opt.commands.estimate import estimate_robust
    from rpb_opt.config.robust import load_robust_config
    from rpb_opt.synthesis import robust as R

    cfg = load_robust_config(args.config, args.overrides)
    inp, info = R.inputs_from_config(cfg)
    fam = inp.family
    gains = {"pole_placement": fam.pole_placement_gain()}
    if args.gain:
        gains["given"] = read_gain(args.gain, fam.m)
    est = time_budget(args, estimate_robust(cfg))  # the inputs are read: the long work starts
    info = {**info, "parameters": inp.box.as_dict(), "n_vertices": inp.box.n_vertices}
    res: dict[str, Any] = {"config": _config_view(cfg, info), "gains": {}}
    for name, K in gains.items():
        res["gains"][name] = _compact(R.analyse_gain(inp, K, name))
    res["time_estimate"] = est
    checked = "given" if args.gain else "pole_placement"
    stable = res["gains"][checked]["worst_case"]["stable_fraction"] == 1.0
    code = stability_exit(args, res, stable, f"the loop with the {checked} gain over the box")
    if args.json:
        print_json(res)
    else:
        _print_analysis(res)
    return code


def _mc_view(inp, gains: dict, cfg, simulate: bool, scans: dict | None = None) -> dict:
    from rpb_opt.synthesis import robust as R

    n_sim = cfg.monte_carlo.time_simulations if simulate else 0
    rig_cfg = cfg.rig_for_simulation() if n_sim else None
    mc = R.monte_carlo(inp, gains, rig_cfg, n_sim, scans=scans)
    return {k: R.summarise_mc(v) for k, v in mc.items()}


def _gain_report(inp, K, name: str, cfg, simulate: bool) -> dict:
    """One gain's entry of ``synth``: worst case and RMS over the vertices and the interior
    plants, and the Monte Carlo summary on the same plants (evaluated once)."""
    from rpb_opt.synthesis import robust as R

    scans: dict[str, dict] = {name: {}}  # the Monte Carlo plants, evaluated once
    a = R.analyse_gain(inp, K, name, detail=False, keep=scans[name])
    mc = _mc_view(inp, {name: K}, cfg, simulate, scans)
    return {
        "k_e": K,
        "k_e_frobenius": float(np.linalg.norm(K)),
        "worst_case": a["worst_case"],
        "nominal": a["nominal"],
        "noise_rms_worst_stable": a["noise_rms_worst_stable"],
        "monte_carlo": mc[name],
    }


class _background:
    """``fn(*args)`` in a thread when the process has a second core (else at ``result()``);
    ``result()`` returns its value or raises its exception."""

    def __init__(self, fn, *args) -> None:
        import threading

        from rpb_opt import linalg

        self._fn, self._args, self._value, self._error = fn, args, None, None
        self._thread, self._done = None, False
        if linalg.batch_workers() > 1:  # the cores this process may use
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    def _run(self) -> None:
        try:
            self._value = self._fn(*self._args)
        except BaseException as exc:  # re-raised in the caller's thread
            self._error = exc
        self._done = True

    def result(self):
        self.wait()
        if self._error is not None:
            raise self._error
        return self._value

    def wait(self) -> None:
        """Until it has run (its exception, if any, is kept for ``result()``)."""
        if self._thread is None:
            if not self._done:
                self._run()
        else:
            self._thread.join()

    def discard(self) -> None:
        """Not needed after all: let a running thread finish; one not started never runs."""
        if self._thread is not None:
            self._thread.join()


def _check_synth_args(args, cfg) -> None:
    """Bad input of ``synth`` as one-line config errors, before any long work."""
    if args.pareto is not None and args.pareto < 2:
        raise ConfigError("--pareto", args.pareto, "a Pareto front needs an integer >= 2 points")
    pole = getattr(args, "compensator", None)
    if pole is not None and not (np.isfinite(pole) and pole > 0):
        raise ConfigError("--compensator", pole, "the low-pass pole is a finite rate > 0 (1/s)")
    syn = cfg.synthesis
    if (pole is not None or syn.compensator_pole is not None) and syn.method != "h2":
        raise ConfigError("synthesis.method", syn.method, "the compensator needs method h2")
    noise = cfg.noise.displacement_std > 0 or cfg.noise.force_std > 0
    if syn.method == "h2" and not noise and syn.accuracy_weight == 0:
        raise ConfigError(
            "noise",
            cfg.noise.model_dump(),
            "with synthesis.accuracy_weight = 0 the H2 cost needs sensor noise (> 0)",
        )


def _synthesise(inp, spec, info, cfg, on_gain=None):
    from rpb_opt.synthesis import h2 as H
    from rpb_opt.synthesis import robust as R

    if cfg.synthesis.method == "min_norm":
        return R.synthesise(inp, spec, info)
    hs = H.H2Spec(spec.noise_weight, spec.accuracy_weight, cfg.synthesis.max_iterations)
    return H.synthesise_h2(inp, spec, info, hs, on_gain=on_gain)


def run_synth(args: argparse.Namespace) -> int:
    from rpb_opt.config.robust import load_robust_config
    from rpb_opt.synthesis import robust as R

    if args.out:  # checked before the synthesis, which takes tens of seconds
        check_output_file(args.out, "--out")
        if Path(args.out).suffix.lower() not in (".json", ".yaml", ".yml"):
            raise ConfigError("--out", args.out, "a gain file ends in .json, .yaml or .yml")
    cfg = load_robust_config(args.config, args.overrides)
    _check_synth_args(args, cfg)
    from rpb_opt.commands.estimate import estimate_robust

    est = time_budget(args, estimate_robust(cfg, True, not args.no_sim, args.pareto))
    inp, info = R.inputs_from_config(cfg)
    spec = R.spec_from_config(cfg)
    # the pole-placement gain's analysis and Monte Carlo do not depend on the synthesis: on
    # a second core, beside it (numpy's linear algebra and the compiled simulation release
    # the interpreter lock; the results are the same as in sequence)
    pp_job = _background(_gain_report, inp, inp.family.pole_placement_gain(), "pole_placement",
                         cfg, not args.no_sim)  # fmt: skip
    # the synthesised gain's analyses start as soon as the gain is fixed, beside its
    # certificates (kept only if the synthesis succeeds and returns that gain)
    early: dict[str, Any] = {}

    def start_report(K: np.ndarray) -> None:
        early["k_e"] = K
        early["job"] = _background(_gain_report, inp, K, "synthesised", cfg, not args.no_sim)

    res = _synthesise(inp, spec, info, cfg, start_report)
    out: dict[str, Any] = {
        "config": _config_view(cfg, {**info, "n_vertices": inp.box.n_vertices}),
        "method": cfg.synthesis.method,
        "success": res.success,
        "k_e": res.k_e,
        "decay_rate": res.alpha,
        "solver": spec.solver,
        "synthesis_time_s": res.time_s,
        "certificate": None if res.certificate is None else res.certificate.summary(),
        "error_polytope_exact": bool(res.box_info.get("error_polytope_exact", False)),
        "diagnosis": res.diagnosis,
        "search": [c.as_dict() for c in res.candidates],
    }
    if cfg.synthesis.method == "h2":
        out["h2"] = {
            k: getattr(res, k)
            for k in (
                "weights",
                "bound",
                "worst_cost",
                "start_cost",
                "iterations",
                "start",
                "point",
            )  # fmt: skip
        }
    pole = args.compensator if args.compensator is not None else cfg.synthesis.compensator_pole
    comp = None
    if pole is not None:
        from rpb_opt.synthesis import h2 as H

        hs = H.H2Spec(spec.noise_weight, spec.accuracy_weight, cfg.synthesis.max_iterations)
        comp = H.synthesise_compensator(inp, spec, pole, res.k_e, info, hs)
        out["compensator"] = {k: v for k, v in comp.items() if k != "setting"}
    if args.pareto:
        out["pareto"] = _pareto(args, cfg, inp, spec, info, res, comp)
    job = early.get("job")
    if res.success:
        if job is not None and np.array_equal(early["k_e"], res.k_e):
            out["synthesised"] = job.result()
        else:
            out["synthesised"] = _gain_report(inp, res.k_e, "synthesised", cfg, not args.no_sim)
    elif job is not None:
        job.discard()  # not reported: the synthesis did not succeed
    out["pole_placement"] = pp_job.result()
    if res.success and args.out:
        write_gain(args.out, res, spec)
        out["written"] = args.out
    out["time_estimate"] = est
    if args.json:
        print_json(out)
    else:
        _print_synth(out)
    if not res.success:  # a computed negative result: one line on stderr says why (exit 1)
        why = " ".join(str((res.diagnosis or {}).get("message") or "no certificate").split())
        print(
            f"rpb-opt: no robust k_e certified over the box: {why}", file=__import__("sys").stderr
        )
    return 0 if res.success else 1


def _pareto(args, cfg, inp, spec, info, res, comp=None) -> dict:
    """The front, the reference gains (paper, k_e = 0, minimum-norm) and the figure."""
    from rpb_opt.synthesis import h2 as H
    from rpb_opt.synthesis import robust as R

    n = int(args.pareto)
    hs = H.H2Spec(max_iterations=cfg.synthesis.max_iterations)
    with _progress(args, n) as bar:
        kb = res.k_e if res.success else None  # the front is balanced at the config's gain
        front = H.pareto_front(inp, spec, n, info, hs, progress=bar, balance_gain=kb)
    st = front.get("setting") or H.setting(inp, spec)
    m = inp.family.m
    mn = R.synthesise(inp, spec, info) if cfg.synthesis.method == "h2" else res
    refs = {"paper (pole placement)": inp.family.pole_placement_gain(), "k_e = 0": np.zeros((m, m))}
    if mn.k_e is not None:
        refs["minimum-norm LMI"] = mn.k_e
    if res.success and res.k_e is not None:
        refs["synthesised (config weights)"] = res.k_e
    markers = {k: H.gain_point(st, K) for k, K in refs.items()}
    if comp is not None and comp["success"]:
        markers[f"low-pass compensator ({comp['pole']:g} 1/s)"] = H.gain_point(
            comp["setting"], comp["k_e"]
        )
    pts = []
    for r, p in zip(front.get("ratios", []), front["points"], strict=True):
        pts.append({"weight_ratio_e_over_u": float(r), "success": p.success, "k_e": p.k_e,
                    "bound": p.bound, "worst_cost": p.worst_cost, **p.point})  # fmt: skip
    fig = args.figure or f"{cfg.name}_pareto.png"
    _pareto_figure(fig, pts, markers, cfg.name)
    return {"points": pts, "markers": markers, "figure": fig, "start": front.get("start")}


class _progress:
    """A rich progress bar on stderr for the front (silent with --json)."""

    def __init__(self, args, n: int) -> None:
        self.args, self.n = args, n

    def __enter__(self):
        if self.args.json:
            return None
        from rich.console import Console
        from rich.progress import Progress

        self.p = Progress(console=Console(stderr=True), transient=True)
        self.p.start()
        task = self.p.add_task("Pareto front", total=self.n)
        return lambda i, n: self.p.update(task, completed=i)

    def __exit__(self, *exc) -> None:
        if not self.args.json:
            self.p.stop()


def _pareto_figure(path: str, pts: list[dict], markers: dict, title: str) -> None:
    """Worst-case u-noise RMS against worst-case e RMS (PNG, Agg canvas, no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ok = [p for p in pts if p["success"]]
    if ok:
        ax.plot([1e6 * p["u_noise_rms_worst"] for p in ok], [1e6 * p["e_rms_worst"] for p in ok],
                "o-", color="C0", label="H2 front (certified)")  # fmt: skip
    for k, (name, mk) in enumerate(markers.items()):
        x, y = 1e6 * mk["u_noise_rms_worst"], 1e6 * mk["e_rms_worst"]
        if not np.isfinite(x) or not np.isfinite(y):
            continue
        lab = name if mk["stable"] else f"{name}: UNSTABLE at {mk['n_unstable_vertices']} vertices"
        ax.plot(x, y, "s" if mk["stable"] else "X", ms=9, color=f"C{k + 1}", label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("worst-case noise-induced u RMS over the vertices [um]")
    ax.set_ylabel("worst-case e RMS (excitation + noise) [um]")
    ax.set_title(f"{title}: from noise first (left) to accuracy first (bottom)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=120)


def write_gain(path: str, res, spec) -> None:
    """k_e, decay rate and certificate (summary, error-LMI Lyapunov matrix) written atomically
    (temporary file in the same directory, then os.replace)."""
    import yaml

    cert = res.certificate
    doc = to_jsonable(
        {
            "k_e": res.k_e,
            "decay_rate": res.alpha,
            "solver": spec.solver,
            "certificate": cert.summary(),
            "lyapunov": {
                k: v
                for k, v in cert.matrices.items()
                if k.endswith(".X") or k.endswith("P_continuous[0]") or k.endswith("P_sampled[0]")
            },
        }
    )
    text = json.dumps(doc, indent=2) if Path(path).suffix.lower() == ".json" else None
    atomic_write_text(path, text if text is not None else yaml.safe_dump(doc, sort_keys=False))


# ---------------------------------------------------------------------------------------
# Human-readable output
# ---------------------------------------------------------------------------------------


def _fmt(x, f=".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, list | tuple | np.ndarray):
        return ", ".join(_fmt(v, f) for v in np.ravel(x))
    return format(float(x), f)


def _box(s, cap) -> str:
    """Largest stable box scale; ">= cap" when it reached the search limit."""
    if s is None:
        return "-"
    if cap is not None and s >= cap:
        return f">= {_fmt(cap, '.3g')} (limit)"
    return _fmt(s)


def _print_analysis(res: dict) -> None:
    from rich.table import Table

    con = console()
    c = res["config"]
    con.print(
        f"[bold]{c['name']}[/bold]: {c['box']['n_vertices']} vertices + "
        f"{c['monte_carlo']['samples']} interior plants, {c['sample_rate_hz']:g} Hz, "
        f"delay {c['delay_samples']} sample(s)"
    )
    t = Table(
        "gain", "|k_e|_F", "worst max Re [1/s]", "worst rho (sampled)", "stable %",
        "largest box", "u noise rms \\[m]", "e noise rms \\[m]",
    )  # fmt: skip
    for name, a in res["gains"].items():
        w, nom = a["worst_case"], a["nominal"]
        t.add_row(
            name,
            _fmt(a["k_e_frobenius"]),
            _fmt(w["max_real"]),
            _fmt(w["spectral_radius"], ".6f"),
            _fmt(100 * w["stable_fraction"], ".1f"),
            _box(a.get("largest_stable_box"), a.get("largest_stable_box_limit")),
            _fmt(np.max(nom["u_noise_rms"]), ".3e"),
            _fmt(np.max(nom["e_noise_rms"]), ".3e"),
        )
    con.print(t)
    for name, a in res["gains"].items():
        b = a.get("boundaries", {})
        lost = [f"{k} {100 * v['low']:+.2f} %" for k, v in b.items() if v["low"] is not None]
        lost += [f"{k} {100 * v['high']:+.2f} %" for k, v in b.items() if v["high"] is not None]
        con.print(
            f"{name}: loses stability alone at: {', '.join(lost) or 'none within 4x the box'}"
        )
        d = a.get("drivers", {})
        if d.get("ranking"):
            con.print(
                f"{name}: drivers (margin change per half-range, 1/s): "
                + ", ".join(f"{k} {d['coefficients'][k]:+.3g}" for k in d["ranking"][:4])
            )


def _print_synth(out: dict) -> None:
    from rich.markup import escape
    from rich.table import Table

    con = console()
    c = out["config"]
    if out["success"]:
        cert = out["certificate"]
        how = (
            f"H2, worst-vertex cost {out['h2']['worst_cost']:.4g} (certified bound "
            f"{out['h2']['bound']:.4g}, start {out['h2']['start_cost']:.4g})"
            if out.get("method") == "h2"
            else f"decay rate {out['decay_rate']:.4g} 1/s"
        )
        con.print(
            f"[bold]{c['name']}[/bold]: robust k_e found ({how}, "
            f"{out['solver']}, {out['synthesis_time_s']:.2f} s); certificate ok, "
            f"smallest relative margin {cert['min_relative_margin']:.3g}"
        )
        con.print(f"k_e = {np.array2string(np.asarray(out['k_e']), precision=4)}")
    else:
        diag = out.get("diagnosis") or {}
        msg = diag.get("message") or "the certificate of the best gain did not pass"
        con.print(f"[bold]{c['name']}[/bold]: no robust k_e: {escape(str(msg))}")
    con.print(
        "error-model vertices span the whole box (multi-affine)"
        if out.get("error_polytope_exact")
        else "error model not shown multi-affine: the LMI holds at vertex and interior "
        "matrices, not provably on the whole box"
    )
    t = Table(
        "gain", "|k_e|_F", "worst max Re [1/s]", "worst rho", "MC stable %",
        "u noise rms \\[m] (median)", "e rms \\[m] (median)", "J2 [%] (median)",
    )  # fmt: skip
    med = lambda d: d["median"] if d else None  # noqa: E731
    for name in ("synthesised", "pole_placement"):
        if name not in out:
            continue
        g = out[name]
        mc = g["monte_carlo"]
        t.add_row(
            name,
            _fmt(g["k_e_frobenius"]),
            _fmt(g["worst_case"]["max_real"]),
            _fmt(g["worst_case"]["spectral_radius"], ".6f"),
            _fmt(100 * mc["stable_fraction"], ".1f"),
            _fmt(med(mc["u_noise_rms"]), ".3e"),
            _fmt(med(mc["e_excitation_rms"]), ".3e"),
            _fmt(med(mc.get("J2_pct")), ".4f"),
        )
    con.print(t)
    if "compensator" in out:
        cp = out["compensator"]
        if cp["success"]:
            mc = cp.get("monte_carlo") or {}
            con.print(
                f"low-pass compensator ({cp['pole']:g} 1/s): k_e = "
                f"{np.array2string(np.asarray(cp['k_e']), precision=4)}, worst-vertex cost "
                f"{cp['worst_cost']:.4g} (certified {cp['bound']:.4g}), worst u noise rms "
                f"{cp['point']['u_noise_rms_worst']:.3e} m, worst e rms "
                f"{cp['point']['e_rms_worst']:.3e} m; Monte Carlo stable "
                f"{100 * mc.get('stable_fraction', float('nan')):.1f} %"
            )
        else:
            con.print(f"low-pass compensator ({cp['pole']:g} 1/s): no certified gain")
    if "pareto" in out:
        pt = Table("point", "w_e / w_u", "certified", "worst u noise rms [m]", "worst e rms [m]")
        for i, p in enumerate(out["pareto"]["points"]):
            u, e = _fmt(p["u_noise_rms_worst"], ".3e"), _fmt(p["e_rms_worst"], ".3e")
            pt.add_row(str(i), _fmt(p["weight_ratio_e_over_u"], ".3g"), str(p["success"]), u, e)
        for name, mk in out["pareto"]["markers"].items():
            flag = "" if mk["stable"] else f" (unstable at {mk['n_unstable_vertices']} vertices)"
            pt.add_row(name + flag, "-", "-", _fmt(mk["u_noise_rms_worst"], ".3e"),
                       _fmt(mk["e_rms_worst"], ".3e"))  # fmt: skip
        con.print(pt)
        con.print(f"figure: {out['pareto']['figure']}")
