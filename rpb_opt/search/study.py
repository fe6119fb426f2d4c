"""A study: its config, store, sweep, and the phases that follow (sensitivity, optimiser,
Pareto front). Running and resuming are the same operation: whatever is in the store is
kept, whatever is missing is computed, so a study killed at any point and resumed ends
with the same table as one that ran straight through.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

import rpb_opt
from rpb_opt.config.base import validation_to_config_error
from rpb_opt.config.study import StudyConfig, canonical_hash, canonical_json
from rpb_opt.errors import RpbError
from rpb_opt.search.executors import (
    ChunkTask,
    DriverForSingleChunks,
    Executor,
    WorkersLost,
    make_executor,
    run_chunk,
)
from rpb_opt.search.metrics import Outcome
from rpb_opt.search.optimise import run_optimiser
from rpb_opt.search.report import pareto_result, summary
from rpb_opt.search.samplers import trial_seed, unit_design
from rpb_opt.search.sensitivity import run_sensitivity
from rpb_opt.search.space import SearchSpace
from rpb_opt.search.storage import Storage, StoreError, TrialRecord, acquire_store_lock

PHASES = ("sweep", "sensitivity", "optimise")


class StudyError(RpbError):
    """A study stopped (e.g. too many consecutive failures) or cannot run."""


class StudyInterrupted(StudyError):
    """The run lost its workers or scheduler; the store keeps every committed chunk and
    ``study resume`` continues it (exit code 3)."""

    exit_code = 3


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _git_dirty() -> bool | None:
    """Whether the source tree has uncommitted changes (None outside a git checkout)."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "--no-optional-locks", "-C", str(root), "status",
                              "--porcelain", "--untracked-files=no"], capture_output=True,
                             text=True, timeout=10, check=False)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(out.stdout.strip()) if out.returncode == 0 else None


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("rpb-opt", "numpy", "scipy", "casadi", "pydantic", "pandas", "pyarrow", "dask",
                "distributed", "control", "cvxpy", "clarabel", "scs"):  # fmt: skip
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    if "rpb-opt" not in out:
        out["rpb-opt"] = rpb_opt.__version__
    return out


def provenance(cfg: StudyConfig, config_text: str | None = None) -> dict[str, Any]:
    return {
        "config_hash": cfg.config_hash(),
        "config_text": config_text,
        **session_provenance(),
    }


def session_provenance() -> dict[str, Any]:
    """Who ran a session on the store: code version, packages, host, time, command line."""
    return {
        "packages": package_versions(),
        "git_commit": _git_commit(),
        "git_dirty": _git_dirty(),
        "platform": platform.platform(),
        "host": platform.node(),
        "created_at": time.time(),
        "argv": list(sys.argv),
        "pid": os.getpid(),
    }


def params_key(params: dict[str, float]) -> str:
    return canonical_json(params)


@dataclass
class ProgressHooks:
    start: Callable[[str, int, int], None] = lambda phase, total, done: None
    advance: Callable[[int], None] = lambda n: None
    stop: Callable[[], None] = lambda: None


class Study:
    """A study in its SQLite store (see :mod:`rpb_opt.search.storage`)."""

    def __init__(self, storage: Storage, cfg: StudyConfig) -> None:
        self.storage = storage
        self.cfg = cfg
        self.space = SearchSpace(tuple(cfg.space))
        self.hash = cfg.config_hash()
        self.chunk_size = int(storage.get_meta("chunk_size", cfg.execution.chunk_size))
        self.hooks = ProgressHooks()
        self._failure_streak = 0
        self._last_reason: str | None = None

    # -- creation / loading ---------------------------------------------------------------
    @classmethod
    def create(cls, cfg: StudyConfig, path: str | Path, overwrite: bool = False,
               config_text: str | None = None) -> Study:  # fmt: skip
        path = Path(path)
        if path.exists():  # only a study store is ever replaced: Storage refuses other files
            with Storage(path) as st:
                n = st.count()
        if path.exists() and not overwrite:
            raise StoreError(
                f"study store {path} already exists ({n} trials): continue it with "
                f"`rpb-opt study resume {path}`, or pass --overwrite"
            )
        lock = acquire_store_lock(path)  # before anything is replaced
        try:
            for suffix in ("", "-wal", "-shm"):
                p = Path(str(path) + suffix)
                if p.exists():
                    p.unlink()
            st = Storage(path, create=True)
        except BaseException:
            lock.close()
            raise
        st._lock_fh = lock
        st.set_many_meta({
            "name": cfg.name,
            "config": cfg.model_dump(mode="json"),
            "config_hash": cfg.config_hash(),
            "provenance": provenance(cfg, config_text),
            "target_size": cfg.target_size(),
            "chunk_size": cfg.execution.chunk_size,
            "param_names": [p.name for p in cfg.space],
            "metric_names": cfg.metric_names(),
            "status": "created",
        })  # fmt: skip
        return cls(st, cfg)

    @classmethod
    def load(cls, path: str | Path) -> Study:
        st = Storage(path)
        try:
            data = st.get_meta("config")
            if data is None:
                raise StoreError(f"{path}: the store holds no study config")
            try:
                cfg = StudyConfig.model_validate(data)
            except ValidationError as exc:
                err = validation_to_config_error(exc, data)
                raise StoreError(f"{path}: the stored config is not valid ({err})") from None
            if cfg.config_hash() != st.get_meta("config_hash"):
                raise StoreError(f"{path}: the stored config does not match its hash")
            return cls(st, cfg)
        except BaseException:
            st.close()  # a refused store keeps no -wal/-shm files
            raise

    def close(self) -> None:
        self.storage.close()

    # -- design ---------------------------------------------------------------------------
    def design_rows(self) -> list[dict[str, float]]:
        return self.space.rows(self.space.from_unit(unit_design(self.cfg)))

    def _record(self, number: int, phase: str, row: dict[str, float], o: Outcome,
                t0: float, t1: float, dur: float, worker: str, source: str | None
                ) -> TrialRecord:  # fmt: skip
        return TrialRecord(number, phase, o.status, row, o.metrics, o.reason,
                           trial_seed(self.cfg.design.seed, number), source, t0, t1, dur,
                           worker)  # fmt: skip

    def _check_failures(self, recs: list[TrialRecord]) -> None:
        limit = self.cfg.execution.max_consecutive_failures
        for r in recs:
            if r.status == "failed":
                self._failure_streak += 1
                self._last_reason = r.reason
                if self._failure_streak >= limit:
                    self.storage.set_meta("status", "stopped")
                    raise StudyError(
                        f"study stopped: {self._failure_streak} trials in a row failed (limit "
                        f"execution.max_consecutive_failures = {limit}); last reason: "
                        f"{self._last_reason}"
                    )
            else:
                self._failure_streak = 0

    def _task(self, index: int, numbers: list[int], rows: list[dict[str, float]]) -> ChunkTask:
        return ChunkTask(self.cfg.model_dump(mode="json"), self.hash, index, numbers, rows)

    # -- sweep ----------------------------------------------------------------------------
    def run_sweep(self, ex: Executor) -> None:
        rows = self.design_rows()
        size = len(rows)
        done = self.storage.numbers("sweep")
        for rec in self.storage.trials_where("phase = 'sweep' AND number < ?", (min(size, 8),)):
            if rec.params != rows[rec.number]:
                raise StoreError(
                    f"{self.storage.path}: stored trial {rec.number} has parameters "
                    f"{rec.params}, but the design gives {rows[rec.number]} (different library "
                    "versions?): the study cannot be resumed reproducibly"
                )
        C = self.chunk_size
        tasks = []
        for k in range(math.ceil(size / C)):
            nums = [n for n in range(k * C, min((k + 1) * C, size)) if n not in done]
            if nums:
                tasks.append(self._task(k, nums, [rows[n] for n in nums]))
        self.hooks.start("sweep", size, len(done))
        if not tasks:
            return
        self.storage.set_meta("status", "running")
        for res in ex.run(run_chunk, tasks):
            dur = (res.finished_at - res.started_at) / max(1, len(res.numbers))
            recs = [
                self._record(
                    n,
                    "sweep",
                    rows[n],
                    o,
                    res.started_at,
                    res.finished_at,
                    dur,
                    res.worker,
                    "design",
                )  # fmt: skip
                for n, o in zip(res.numbers, res.outcomes, strict=True)
            ]
            self.storage.add_trials(recs)
            self.hooks.advance(len(recs))
            self._check_failures(recs)

    # -- evaluating given points (sensitivity, optimiser) -------------------------------------
    def cache(self) -> dict[str, TrialRecord]:
        return {params_key(t.params): t for t in self.storage.trials()}

    def evaluate_points(self, X: np.ndarray, phase: str, source: str, ex: Executor,
                        cache: dict[str, TrialRecord] | None = None
                        ) -> list[TrialRecord]:  # fmt: skip
        """Trials for free-parameter points X (n, d): taken from the store when the same
        parameters were evaluated before, else evaluated and committed in number order."""
        cache = self.cache() if cache is None else cache
        rows = self.space.rows(X)
        out: list[TrialRecord | None] = [None] * len(rows)
        new: dict[str, list[int]] = {}
        for i, r in enumerate(rows):
            key = params_key(r)
            if key in cache:
                out[i] = cache[key]
            else:
                new.setdefault(key, []).append(i)
        if new:
            first = max(self.storage.max_number() + 1, self.cfg.target_size())
            keys = list(new)
            numbers = {k: first + j for j, k in enumerate(keys)}
            C = self.chunk_size
            tasks = []
            for c in range(0, len(keys), C):
                ks = keys[c : c + C]
                tasks.append(self._task(c // C, [numbers[k] for k in ks],
                                        [rows[new[k][0]] for k in ks]))  # fmt: skip
            buffered: dict[int, Any] = {}
            nxt = 0
            for res in ex.run(run_chunk, tasks):
                buffered[res.index] = res
                while nxt in buffered:  # commit in number order: a kill leaves a prefix
                    r = buffered.pop(nxt)
                    dur = (r.finished_at - r.started_at) / max(1, len(r.numbers))
                    recs = []
                    for n, o, k in zip(r.numbers, r.outcomes, keys[nxt * C : nxt * C + C],
                                       strict=True):  # fmt: skip
                        recs.append(self._record(n, phase, rows[new[k][0]], o, r.started_at,
                                                 r.finished_at, dur, r.worker, source))  # fmt: skip
                    self.storage.add_trials(recs)
                    self.hooks.advance(len(recs))
                    for rec, k in zip(recs, keys[nxt * C : nxt * C + C], strict=True):
                        cache[k] = rec
                        for i in new[k]:
                            out[i] = rec
                    self._check_failures(recs)
                    nxt += 1
        return out  # type: ignore[return-value]

    # -- whole run ------------------------------------------------------------------------
    def run(self, executor: Executor | None = None, progress: bool = False) -> dict[str, Any]:
        """Run (or resume) every phase; returns the summary."""
        self.storage.acquire_lock()  # one writer per store
        hist = self.storage.get_meta("provenance_history", [])
        hist.append({**session_provenance(), "done_before": self.storage.count()})
        self.storage.set_meta("provenance_history", hist)
        own = executor is None
        ex = executor or make_executor(self.cfg.execution.executor, self.cfg.execution.workers,
                                       self.cfg.execution.address, warm=self.cfg)  # fmt: skip
        self._failure_streak = 0
        bar = _RichProgress() if progress else nullcontext()
        n_retries = len(ex.retries)
        try:
            with bar as pb:
                if pb is not None:
                    self.hooks = pb.hooks()
                self.run_sweep(ex)
                # later phases: a lone chunk (an IPOPT check, a small population) runs here
                small = DriverForSingleChunks(ex) if ex.name == "local" else ex
                if self.cfg.sensitivity.enabled:
                    run_sensitivity(self, small)
                if self.cfg.optimiser.method != "none":
                    run_optimiser(self, small)

                self.storage.set_result("pareto", pareto_result(self))
        except WorkersLost as exc:
            self.storage.set_meta("status", "stopped")
            raise StudyInterrupted(
                f"study interrupted: {exc}; the store keeps {self.storage.count()} trials: "
                f"continue with `rpb-opt study resume {self.storage.path}`"
            ) from None
        finally:
            self.hooks = ProgressHooks()
            self._record_execution(ex, ex.retries[n_retries:])
            if own:
                ex.close()
        self.storage.set_meta("status", "complete")

        return summary(self)

    def _record_execution(self, ex: Executor, retries: list[dict[str, Any]]) -> None:
        """The session's executor and its bounded resubmissions of lost chunks, in the
        provenance history."""
        try:
            hist = self.storage.get_meta("provenance_history", [])
            if not hist:
                return
            info = {"executor": ex.name, "workers": ex.workers, "retries": list(retries)}
            if ex.name == "local":
                info["max_retries"] = getattr(ex, "max_retries", None)
            if ex.name == "dask":
                info["dask_allowed_failures"] = getattr(ex, "allowed_failures", None)
            hist[-1]["execution"] = info
            self.storage.set_meta("provenance_history", hist)
        except Exception:  # noqa: S110 - never mask the error that ended the run
            pass


class _RichProgress:
    """A rich progress bar on stderr (one task per phase)."""

    def __enter__(self):
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,  # fmt: skip
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TimeRemainingColumn(),
            console=Console(stderr=True), transient=False,
        )  # fmt: skip
        self.task = None
        self.t0 = time.perf_counter()
        self.n = 0
        return self

    def __exit__(self, *exc):
        # shown from its first phase on: a run that fails before any (a corrupted store
        # met by resume) prints its one error line without an empty bar line before it
        if self.task is not None:
            self.progress.__exit__(*exc)

    def hooks(self) -> ProgressHooks:
        def start(phase: str, total: int, done: int) -> None:
            if self.task is None:
                self.progress.start()
            self.task = self.progress.add_task(phase, total=total or None, completed=done, rate="")
            self.t0, self.n = time.perf_counter(), 0

        def advance(n: int) -> None:
            if self.task is None:
                start("trials", 0, 0)
            self.n += n
            rate = self.n / max(time.perf_counter() - self.t0, 1e-9)
            self.progress.update(self.task, advance=n, rate=f"{rate:.0f} trials/s")

        return ProgressHooks(start, advance)


def open_study(path: str | Path) -> Study:
    return Study.load(path)


def default_store(cfg: StudyConfig) -> Path:
    return Path(cfg.store) if cfg.store else Path("studies") / f"{cfg.name}.sqlite"


def run_study(cfg: StudyConfig, store: str | Path | None = None, overwrite: bool = False,
              executor: Executor | None = None, progress: bool = False,
              config_text: str | None = None) -> dict[str, Any]:  # fmt: skip
    """Create a study store and run the study; returns its summary."""
    study = Study.create(cfg, store or default_store(cfg), overwrite, config_text)
    try:
        return study.run(executor, progress)
    finally:
        study.close()


def resume_study(store: str | Path, executor: Executor | None = None,
                 progress: bool = False) -> dict[str, Any]:  # fmt: skip
    study = Study.load(store)
    try:
        return study.run(executor, progress)
    finally:
        study.close()


def env_summary() -> dict[str, Any]:
    return {"cpu_count": os.cpu_count(), "platform": platform.platform()}


def dumps(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True)


__all__ = ["Study", "StudyError", "open_study", "run_study", "resume_study", "canonical_hash"]
