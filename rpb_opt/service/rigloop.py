"""Rig in the loop: measured trials beside the model's prediction, and the next parameter
sets to test.

The proposal ranks the study's complete, feasible trials by their objectives corrected with
the rig's measurements: the model error (measured - predicted) seen at the told trials is
interpolated to every candidate by inverse-squared-distance weighting in the unit cube of
the free parameters (Shepard's method), so a region where the rig measured worse than
predicted drops in the ranking. With several objectives the candidates are the
non-dominated set of the corrected values, ordered by the first objective.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rpb_opt.search.report import non_dominated, objective_matrix, violation

__all__ = ["latest_measurements", "corrected_objectives", "propose", "comparison", "ResidualGP",
           "observations", "correction_models", "propose_new", "propose_new_in_store",
           "AskChannel", "AskCancelled"]  # fmt: skip


def latest_measurements(rows: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """The newest measurement per trial number (rows ordered by id; measurements of asked
    new points have no trial number and are left out)."""
    out: dict[int, dict[str, Any]] = {}
    for r in rows:
        if r.get("trial") is not None:
            out[int(r["trial"])] = r
    return out


def _unit(study, recs) -> np.ndarray:
    sp = study.space
    if not sp.free_names:
        return np.zeros((len(recs), 0))
    X = np.array([sp.free_vector(r.params) for r in recs], dtype=float)
    return sp.to_unit(X)


def corrected_objectives(study, recs, told: dict[int, dict[str, Any]]) -> np.ndarray:
    """Objective matrix (to minimise) of ``recs`` with the measured model error
    interpolated in (exact at the told trials)."""
    cfg = study.cfg
    F = objective_matrix(cfg, recs)
    by_num = {r.number: r for r in study.storage.trials()}
    told_recs = [by_num[n] for n in told if n in by_num and by_num[n].metrics is not None]
    if not told_recs:
        return F
    U = _unit(study, recs)
    Ut = _unit(study, told_recs)
    for j, o in enumerate(cfg.objectives):
        sign = -1.0 if o.direction == "maximize" else 1.0
        res, pts = [], []
        for k, tr in enumerate(told_recs):
            m = told[tr.number]["metrics"]
            if o.metric in m:
                res.append(sign * (m[o.metric] - tr.metrics[o.metric]))
                pts.append(Ut[k])
        if not res:
            continue
        R, P = np.array(res), np.array(pts)
        d2 = ((U[:, None, :] - P[None, :, :]) ** 2).sum(axis=2) if U.shape[1] else np.zeros(
            (len(recs), len(res)))  # fmt: skip
        exact = d2 <= 1e-24
        w = 1.0 / np.maximum(d2, 1e-24)
        corr = (w @ R) / w.sum(axis=1)
        hit = exact.any(axis=1)
        corr[hit] = R[np.argmax(exact[hit], axis=1)]
        F[:, j] = F[:, j] + corr
    return F


def propose(study, told: dict[int, dict[str, Any]], asked: set[int], n: int) -> list[dict]:
    """The ``n`` trials worth testing next on the rig (untold, not asked before)."""
    cfg = study.cfg
    recs = [r for r in study.storage.trials()
            if r.status == "complete" and violation(cfg, r.metrics) == 0.0
            and r.number not in told]  # fmt: skip
    fresh = [r for r in recs if r.number not in asked]
    recs = fresh or recs
    if not recs:
        return []
    F = corrected_objectives(study, recs, told)
    order: list[int] = []
    remaining = np.arange(len(recs))
    while len(order) < n and remaining.size:
        mask = non_dominated(F[remaining]) if F.shape[1] > 1 else np.zeros(remaining.size, bool)
        if F.shape[1] == 1:
            mask[np.argmin(F[remaining, 0])] = True
        front = remaining[mask]
        front = front[np.argsort(F[front, 0], kind="stable")]
        order.extend(int(i) for i in front)
        remaining = remaining[~mask]
    out = []
    for i in order[:n]:
        r = recs[i]
        out.append({
            "trial": r.number, "phase": r.phase, "params": r.params, "predicted": r.metrics,
            "corrected_objectives": {o.metric: float(F[i, j]) * (-1.0 if o.direction ==
                                     "maximize" else 1.0) for j, o in enumerate(cfg.objectives)},
        })  # fmt: skip
    return out


def comparison(study, rows: list[dict[str, Any]],
               asked: dict[int, dict[str, Any]] | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Per measurement and metric: predicted, measured, uncertainty, error and the error in
    units of the measurement's standard uncertainty (the prediction of an asked new point
    is the one stored with the ask)."""
    by_num = {r.number: r for r in study.storage.trials()}
    asked = asked or {}
    out = []
    for m in rows:
        if m.get("ask_id") is not None:
            a = asked.get(int(m["ask_id"])) or {}
            pred = a.get("predicted") or {}
            params = a.get("params")
        else:
            rec = by_num.get(int(m["trial"]))
            pred = (rec.metrics or {}) if rec is not None else {}
            params = None if rec is None else rec.params
        per = {}
        for k, v in m["metrics"].items():
            p = pred.get(k)
            u = m["uncertainty"].get(k)
            err = None if p is None else v - p
            per[k] = {"predicted": p, "measured": v, "uncertainty": u, "error": err,
                      "relative_error": None if p in (None, 0) else err / abs(p),
                      "z": None if (err is None or not u) else err / u}  # fmt: skip
        out.append({"trial": None if m.get("trial") is None else int(m["trial"]),
                    "ask": m.get("ask_id"), "params": params, "metrics": per,
                    "notes": m["notes"], "package_id": m["package_id"],
                    "told_by": m["told_by"], "created_at": m["created_at"]})  # fmt: skip
    return out


# -- new parameter sets: the study's optimiser on the measurement-corrected objective ------
class ResidualGP:
    """Gaussian-process model of one metric's model error r(u) = measured - predicted over
    the unit cube u of the free parameters (universal kriging with a constant trend):

        r(u) = mu + f(u),   f ~ GP(0, s2 exp(-|u - u'|^2 / (2 l^2))),
        r_i observed with variance sigma_i^2 (the measurement's standard uncertainty),

    mu by generalised least squares, (l, s2) maximising the restricted (REML) likelihood on
    a log grid (Rasmussen & Williams 2006, eqs. 2.25-2.26 and 2.41-2.42, with the constant
    trend of sec. 2.7). Why a GP: a rig campaign tells few trials, the error is smooth in
    the parameters, and the next set to test needs the uncertainty of the correction; the
    constant trend carries a global calibration offset (one told trial corrects everything
    by its error), the kernel part the local structure, decaying to the trend far from the
    told trials."""

    LENGTHS = np.geomspace(0.05, 2.0, 16)
    VARIANCES = np.geomspace(1e-3, 1e2, 16)
    JITTER = 1e-8

    def __init__(self, U: np.ndarray, r: np.ndarray, sd: np.ndarray) -> None:
        self.U = np.atleast_2d(np.asarray(U, dtype=float))
        r = np.asarray(r, dtype=float)
        self.scale = float(max(np.max(np.abs(r)), np.max(sd, initial=0.0), 1e-300))
        y = r / self.scale
        nv = (np.asarray(sd, dtype=float) / self.scale) ** 2 + self.JITTER
        D2 = ((self.U[:, None, :] - self.U[None, :, :]) ** 2).sum(axis=2)
        one = np.ones(len(y))
        best = None
        for ell in self.LENGTHS:
            E = np.exp(-D2 / (2.0 * ell * ell))
            for s2 in self.VARIANCES:
                K = s2 * E + np.diag(nv)
                try:
                    L = np.linalg.cholesky(K)
                except np.linalg.LinAlgError:
                    continue
                Ki1 = _cho(L, one)
                a = float(one @ Ki1)
                mu = float(Ki1 @ y) / a
                res = y - mu
                Kir = _cho(L, res)
                nll = 0.5 * res @ Kir + np.log(np.diag(L)).sum() + 0.5 * np.log(a)
                if best is None or nll < best[0]:
                    best = (nll, ell, s2, L, Ki1, a, mu, Kir)
        _, self.length, self.variance, self._L, self._Ki1, self._a, mu, self._alpha = best
        self.trend = mu * self.scale

    def predict(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the model error at unit-cube points U (m, d)."""
        U = np.atleast_2d(np.asarray(U, dtype=float))
        d2 = ((U[:, None, :] - self.U[None, :, :]) ** 2).sum(axis=2)
        k = self.variance * np.exp(-d2 / (2.0 * self.length**2))  # (m, n)
        mean = self.trend / self.scale + k @ self._alpha
        V = np.linalg.solve(self._L, k.T)  # L^-1 k*
        u = 1.0 - k @ self._Ki1
        var = self.variance - (V * V).sum(axis=0) + u * u / self._a
        return mean * self.scale, np.sqrt(np.maximum(var, 0.0)) * self.scale


def _cho(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    from scipy.linalg import solve_triangular

    return solve_triangular(L.T, solve_triangular(L, b, lower=True), lower=False)


def observations(study, told_rows: list[dict[str, Any]],
                 asked: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:  # fmt: skip
    """Every told point with the model's prediction there: told store trials (prediction
    from the store) and told asked points (prediction stored with the ask); the newest
    measurement per point."""
    by_num = {r.number: r for r in study.storage.trials()}
    latest: dict[tuple, dict[str, Any]] = {}
    for m in told_rows:
        key = ("ask", int(m["ask_id"])) if m.get("ask_id") is not None else ("trial", m["trial"])
        latest[key] = m
    out = []
    for (kind, ident), m in latest.items():
        if kind == "trial":
            rec = by_num.get(int(ident))
            if rec is None or rec.metrics is None:
                continue
            params, pred = rec.params, rec.metrics
        else:
            a = asked.get(int(ident))
            if a is None or a.get("predicted") is None:
                continue
            params, pred = a["params"], a["predicted"]
        out.append({"kind": kind, "id": int(ident), "params": params, "predicted": pred,
                    "measured": m["metrics"], "uncertainty": m["uncertainty"]})  # fmt: skip
    return out


def correction_models(study, obs: list[dict[str, Any]]) -> dict[str, ResidualGP]:
    """One :class:`ResidualGP` per objective or constraint metric that has measurements."""
    cfg, sp = study.cfg, study.space
    wanted = [o.metric for o in cfg.objectives] + [c.metric for c in cfg.constraints]
    out = {}
    for k in dict.fromkeys(wanted):
        pts = [o for o in obs if k in o["measured"] and o["predicted"].get(k) is not None]
        if not pts:
            continue
        U = sp.to_unit(np.array([sp.free_vector(o["params"]) for o in pts]))
        r = np.array([o["measured"][k] - o["predicted"][k] for o in pts])
        sd = np.array([float(o["uncertainty"].get(k) or 0.0) for o in pts])
        out[k] = ResidualGP(U, r, sd)
    return out


class _Point:
    """A trial-like view (``metrics``, ``status``) for the report helpers."""

    def __init__(self, metrics: dict[str, float] | None) -> None:
        self.metrics = metrics
        self.status = "complete" if metrics is not None else "failed"


def propose_new(study, obs: list[dict[str, Any]], asked_params: list[dict[str, float]],
                n: int, budget: int = 300, min_separation: float = 0.02,
                exploration: float = 0.0,
                progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:  # fmt: skip
    """``n`` new parameter sets (no store trial, no earlier ask) from the study's
    derivative-free optimiser (differential evolution with the study's population size and
    seed, started from the best corrected trial) run on the objectives corrected by the
    measured model error: for every candidate the model (the study's evaluator) predicts
    the metrics, :func:`correction_models` adds the expected model error and its standard
    deviation. With several objectives one search per scalarisation of the study (weighted
    sums or epsilon constraints), ``budget`` model evaluations in all; the proposals are
    the corrected-feasible, corrected-non-dominated candidates ordered by the first
    objective, at least ``min_separation`` apart in the unit cube.

    ``exploration`` = kappa > 0 searches and ranks on the lower confidence bound of each
    corrected objective (to minimise; maximised ones mirrored),

        LCB_j(u) = model_j(u) + mean_j(u) - kappa * std_j(u),

    with mean_j, std_j the correction model's predictive mean and standard deviation
    (Srinivas et al. 2010, GP-UCB; Rasmussen & Williams 2006, eq. 2.26): a set where the
    model error is uncertain, far from the told ones, is worth testing for what the rig
    would teach. Feasibility is judged on the corrected mean; kappa = 0 is pure
    exploitation of the corrected model.

    ``progress(evaluations, planned)``, if given, is called before the first search and
    after every batch of model evaluations (one generation of a search) with the model
    evaluations done so far and the most the searches will make (each stops earlier when
    its population converges); an exception it raises stops the search there. It only
    observes: the result is the same with or without it."""
    from scipy.optimize import differential_evolution

    from rpb_opt.search.metrics import Evaluator
    from rpb_opt.search.optimise import scalarisations

    cfg, sp = study.cfg, study.space
    d = sp.dim
    if d == 0:
        return {"proposals": [], "evaluations": 0, "searches": []}
    gps = correction_models(study, obs)
    ev = Evaluator(cfg)
    recs = study.storage.trials()
    seen = [sp.free_vector(r.params) for r in recs] + [sp.free_vector(p) for p in asked_params]
    seen_u = sp.to_unit(np.array(seen)) if seen else np.zeros((0, d))
    scs = scalarisations(study, recs)
    pool: list[tuple[np.ndarray, dict[str, float] | None, dict[str, Any] | None]] = []

    def correct(U: np.ndarray, metrics: list[dict[str, float] | None]):
        corr = {k: g.predict(U) for k, g in gps.items()}
        out = []
        for i, m in enumerate(metrics):
            if m is None:
                out.append(None)
                continue
            c = dict(m)
            std = {}
            for k, (mu, sd) in corr.items():
                c[k] = m[k] + float(mu[i])
                std[k] = float(sd[i])
            out.append((c, std))
        return out

    def optimistic(c: dict[str, float], std: dict[str, float]) -> dict[str, float]:
        """The corrected metrics with each objective at its lower confidence bound."""
        if exploration <= 0.0:
            return c
        out = dict(c)
        for o in cfg.objectives:
            if o.metric in std:
                sign = -1.0 if o.direction == "maximize" else 1.0
                out[o.metric] = c[o.metric] - sign * exploration * std[o.metric]
        return out

    def values(sc, corrected) -> np.ndarray:
        pts = [_Point(None if c is None else optimistic(*c)) for c in corrected]
        F = objective_matrix(cfg, pts)
        viol = [0.0 if c is None else violation(cfg, c[0]) for c in corrected]
        viol = [float("inf") if p.metrics is None else v for p, v in zip(pts, viol, strict=True)]
        return np.array([sc.value(F[i], viol[i]) for i in range(len(pts))])

    def model(U: np.ndarray) -> list[dict[str, float] | None]:
        outs = ev.evaluate(sp.rows(sp.from_unit(U)))
        return [o.metrics if o.status == "complete" else None for o in outs]

    ok = [r for r in recs if r.status == "complete"]
    U_ok = sp.to_unit(np.array([sp.free_vector(r.params) for r in ok])) if ok else None
    corr_ok = correct(U_ok, [r.metrics for r in ok]) if ok else []
    opt = cfg.optimiser
    per = max(1, budget // max(1, len(scs)))
    gens = max(1, per // (opt.popsize * d) - 1)
    # differential evolution evaluates its population (max(5, popsize * d) members) once
    # at the start and once per generation
    planned = len(scs) * max(5, opt.popsize * d) * (gens + 1)
    if progress is not None:
        progress(0, planned)
    searches, nfev = [], 0
    for j, sc in enumerate(scs):
        x0 = None
        if ok:
            v = values(sc, corr_ok)
            x0 = np.clip(U_ok[int(np.argmin(v))], 0.0, 1.0)

        def f(U: np.ndarray, sc=sc) -> np.ndarray:
            U = np.clip(np.atleast_2d(U.T if U.ndim == 2 else U[None]), 0.0, 1.0)
            corrected = correct(U, model(U))
            pool.extend((U[i], None if c is None else c[0], None if c is None else c[1])
                        for i, c in enumerate(corrected))  # fmt: skip
            if progress is not None:
                progress(len(pool), planned)  # every point of the pool is one model run
            return values(sc, corrected)

        res = differential_evolution(
            f, [(0.0, 1.0)] * d, popsize=opt.popsize, maxiter=gens, tol=opt.tol,
            rng=opt.seed + 7919 * len(obs) + j, polish=False, init="latinhypercube",
            vectorized=True, updating="deferred", x0=x0)  # fmt: skip
        searches.append({"label": sc.label, "evaluations": len(pool) - nfev,
                         "generations": int(res.nit), "value": float(res.fun)})  # fmt: skip
        nfev = len(pool)
    # candidates: corrected-feasible, unseen; fronts of the corrected objectives
    cand = [(u, c, s) for u, c, s in pool if c is not None and violation(cfg, c) == 0.0]
    if seen_u.shape[0]:
        cand = [t for t in cand if np.min(((seen_u - t[0]) ** 2).sum(axis=1)) > 1e-18]
    out: list[dict[str, Any]] = []
    if cand:
        F = objective_matrix(cfg, [_Point(optimistic(c, sd)) for _, c, sd in cand])
        order: list[int] = []
        remaining = np.arange(len(cand))
        while remaining.size:
            if F.shape[1] > 1:
                mask = non_dominated(F[remaining])
            else:
                mask = F[remaining, 0] == F[remaining, 0].min()
            front = remaining[mask]
            order.extend(int(i) for i in front[np.argsort(F[front, 0], kind="stable")])
            remaining = remaining[~mask]
        picked: list[int] = []
        for sep in (min_separation, 1e-9):
            for i in order:
                if len(picked) >= n:
                    break
                if i in picked:
                    continue
                if all(np.sum((cand[i][0] - cand[k][0]) ** 2) > sep * sep for k in picked):
                    picked.append(i)
        X = sp.from_unit(np.array([cand[i][0] for i in picked])) if picked else []
        rows = sp.rows(X) if picked else []
        for i, row in zip(picked, rows, strict=True):
            u, c, s = cand[i]
            pred = {k: v for k, v in zip(*_model_of(c, gps, u), strict=True)}
            out.append({
                "params": row, "predicted": pred,
                "corrected": {k: {"value": c[k], "std": s[k]} for k in gps},
                "corrected_objectives": {o.metric: c[o.metric] for o in cfg.objectives},
                "acquisition": {o.metric: optimistic(c, s)[o.metric] for o in cfg.objectives},
            })  # fmt: skip
    models = {k: {"trend": g.trend, "length_scale": float(g.length), "std": g.scale
                  * float(np.sqrt(g.variance)), "told": int(len(g.U))}
              for k, g in gps.items()}  # fmt: skip
    return {"proposals": out, "evaluations": nfev, "searches": searches,
            "correction": models, "exploration": exploration}  # fmt: skip


def _model_of(corrected: dict[str, float], gps: dict[str, ResidualGP], u: np.ndarray):
    """The model's own metrics back from corrected ones (the correction subtracted)."""
    keys = list(corrected)
    vals = []
    for k in keys:
        v = corrected[k]
        if k in gps:
            v = v - float(gps[k].predict(u[None])[0][0])
        vals.append(v)
    return keys, vals


class AskCancelled(Exception):
    """A search stopped by its cancel request after ``evaluations`` model evaluations."""

    def __init__(self, evaluations: int, planned: int | None) -> None:
        super().__init__(f"cancelled after {evaluations} model evaluations")
        self.evaluations, self.planned = evaluations, planned


class AskChannel:
    """The files through which an asynchronous ask's search, run in another process, and
    the server's HTTP processes talk (a folder per ask job):

    - ``progress.json``: ``{"evaluations", "planned"}``, replaced atomically by the search
      process after every batch of model evaluations (a reader never sees half a file);
    - ``decision``: ``cancel`` or ``store``, made once by whoever comes first (a cancel
      request, or the server storing the finished search's proposals) with an atomic
      ``link``, so that a job is never both cancelled and stored; the search checks it
      after every batch and stops at ``cancel``;
    - ``job.json`` and ``result.json``: what was asked, and the outcome, written by the
      server."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    def _write(self, name: str, obj: Any) -> None:
        tmp = self.folder / f".{name}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps(obj))
        os.replace(tmp, self.folder / name)

    def _read(self, name: str) -> Any:
        try:
            return json.loads((self.folder / name).read_text())
        except FileNotFoundError:
            return None

    def report(self, evaluations: int, planned: int) -> None:
        self._write("progress.json", {"evaluations": int(evaluations), "planned": int(planned)})

    def progress(self) -> dict[str, int]:
        return self._read("progress.json") or {"evaluations": 0, "planned": None}

    def write_job(self, job: dict[str, Any]) -> None:
        self._write("job.json", job)

    def job(self) -> dict[str, Any] | None:
        return self._read("job.json")

    def write_result(self, result: dict[str, Any]) -> None:
        self._write("result.json", result)

    def result(self) -> dict[str, Any] | None:
        return self._read("result.json")

    def decision(self) -> str | None:
        try:
            return (self.folder / "decision").read_text()
        except FileNotFoundError:
            return None

    def decide(self, what: str) -> str:
        """Make the decision ``what`` unless one was made; the decision in force."""
        tmp = self.folder / f".decision.{os.getpid()}.{what}"
        tmp.write_text(what)
        try:
            os.link(tmp, self.folder / "decision")  # fails if it exists: one decision
        except FileExistsError:
            pass
        finally:
            tmp.unlink()
        return self.decision() or what


def propose_new_in_store(store: str, told_rows: list[dict[str, Any]],
                         asked: dict[int, dict[str, Any]], n: int, budget: int,
                         exploration: float = 0.0,
                         channel: str | None = None) -> dict[str, Any]:  # fmt: skip
    """:func:`propose_new` for the study store at ``store`` (read only): the entry point of
    the server's ask process, so the model evaluations never hold the HTTP server's GIL.

    With ``channel`` (an :class:`AskChannel` folder) the search reports its model
    evaluations there and stops when a cancel is decided; a cancelled search returns
    ``{"cancelled": True, "evaluations": k, "planned": ...}``."""
    from rpb_opt.search.study import Study

    ch = AskChannel(channel) if channel is not None else None
    if ch is not None and ch.decision() == "cancel":  # cancelled while queued
        return {"cancelled": True, "evaluations": 0, "planned": None}

    def progress(evaluations: int, planned: int) -> None:
        ch.report(evaluations, planned)
        if ch.decision() == "cancel":
            raise AskCancelled(evaluations, planned)

    study = Study.load(store)
    try:
        obs = observations(study, told_rows, asked)
        try:
            res = propose_new(study, obs, [a["params"] for a in asked.values()], n, budget,
                              exploration=exploration,
                              progress=None if ch is None else progress)  # fmt: skip
        except AskCancelled as e:
            return {"cancelled": True, "evaluations": e.evaluations, "planned": e.planned}
        res["told"] = len(obs)
        return res
    finally:
        study.close()
