"""The HTTP API (v1) and the dashboard: FastAPI on uvicorn.

JSON in and out; every refusal is ``{"error": "<one line>"}`` with a 4xx status, the line
being the message the CLI prints for the same input. Bodies larger than the configured limit
are refused with 413 by :class:`BodyLimit` before anything reads them.
"""

from __future__ import annotations

import io
import json
import os
import secrets
import socket
import tarfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import sqlalchemy as sa
from fastapi import Depends, FastAPI, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from rpb_opt.errors import RpbError
from rpb_opt.serialise import to_jsonable
from rpb_opt.service import queue, rigloop
from rpb_opt.service.auth import Principal, authenticate, check_secret, parse_token
from rpb_opt.service.db import (
    asks,
    dumps,
    exports,
    jobs,
    loads,
    make_engine,
    make_read_engine,
    measurements,
    read_retry,
    studies,
    tokens,
    touch,
)
from rpb_opt.service.library import library_files, parse_body, submission_config
from rpb_opt.service.notify import Invalidator
from rpb_opt.service.summaries import StoreState, _read_store_state, read_summary, state_key_text

__all__ = ["Settings", "create_app", "BodyLimit", "ApiError", "StoreState", "store_state",
           "store_fingerprint"]  # fmt: skip

STATIC = Path(__file__).parent / "static"
# a running study's summary (best trials, Pareto front) is at most this old in a status
SUMMARY_MAX_AGE = 1.0


@dataclass
class Settings:
    """What a server serves: data folder, database, config library and limits."""

    data: Path
    database: str
    configs: list[Path] = field(default_factory=list)
    max_body_bytes: int = 1_000_000
    max_studies_per_user: int = 50


class ApiError(Exception):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status, self.message = status, message


class BodyLimit:
    """ASGI middleware: refuse bodies over ``limit`` bytes (413) by their Content-Length, or
    while they stream in, before the application parses them."""

    def __init__(self, app, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        msg = (f"request body larger than the server's limit of {self.limit} bytes "
               "(serve --max-body-bytes)")  # fmt: skip
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = self.limit + 1
                if n > self.limit:
                    return await _send_json(send, 413, {"error": msg})
        # read the body here, at most limit + 1 bytes, then hand it on: an oversized body
        # streamed without Content-Length is refused before the application sees it
        chunks: list[bytes] = []
        seen = 0
        more = True
        while more:
            m = await receive()
            if m["type"] == "http.disconnect":
                return
            chunks.append(m.get("body", b""))
            seen += len(chunks[-1])
            more = m.get("more_body", False)
            if seen > self.limit:
                return await _send_json(send, 413, {"error": msg})
        body = b"".join(chunks)
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        t0 = time.perf_counter()

        async def timed(message):
            # Server-Timing: the time from the whole request read to the response start,
            # so a client can tell the server's share of its latency from queueing
            if message["type"] == "http.response.start":
                dur = f"app;dur={1e3 * (time.perf_counter() - t0):.2f}".encode()
                message = {**message, "headers": [*message.get("headers", []),
                                                  (b"server-timing", dur)]}  # fmt: skip
            await send(message)

        await self.app(scope, replay, timed)


async def _send_json(send, status: int, obj: Any) -> None:
    body = dumps(obj).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode())]})  # fmt: skip
    await send({"type": "http.response.body", "body": body})


class TellBody(BaseModel):
    metrics: dict[str, float] = Field(description="measured metric values (metric: value)")
    uncertainty: dict[str, float] = Field(
        default_factory=dict, description="standard uncertainty per metric"
    )
    notes: str | None = Field(default=None, max_length=10_000)
    package_id: str | None = Field(
        default=None, max_length=100, description="export id or checksum of the package run"
    )


class AskBody(BaseModel):
    n: int = Field(default=1, ge=1, le=100, description="parameter sets wanted")
    source: Literal["new", "trials"] = Field(
        default="new",
        description="new: new parameter sets from the study's optimiser on the "
        "measurement-corrected objectives; trials: the study's evaluated trials re-ranked",
    )
    budget: int = Field(default=300, ge=10, le=5000,
                        description="model evaluations of the search (source new)")  # fmt: skip
    exploration: float = Field(
        default=0.0, ge=0.0, le=10.0,
        description="kappa of the lower confidence bound mean - kappa * std of the corrected "
        "objectives (source new): 0 exploits the corrected model, larger values prefer sets "
        "where the model error is uncertain")  # fmt: skip
    wait: bool = Field(
        default=True,
        description="source new: true holds the request until the search is done and "
        "answers the proposals; false answers 202 at once with an ask job, whose progress "
        "(model evaluations) GET /v1/studies/{id}/ask-jobs/{job} gives and DELETE cancels",
    )


class ExportBody(BaseModel):
    trial: int | None = Field(default=None, description="trial number (default: the best)")
    objective: str | None = Field(default=None, description="objective that defines 'best'")
    allow_uncertified: bool = False
    robust: bool = Field(default=True, description="a robust k_e synthesised over the study's "
                         "uncertainty box (or the rig's default tolerances); false: the "
                         "pole-placement gain certified at the configured plant only "
                         "(`study export --nominal-only`)")  # fmt: skip
    synthesis: Literal["h2", "min_norm"] = Field(
        default="h2", description="how the robust k_e is synthesised (`study export --synthesis`)"
    )


def create_app(settings: Settings) -> FastAPI:
    engine = make_engine(settings.database)
    data = settings.data
    roots = list(settings.configs)
    app = FastAPI(title="rpb-opt", version="1",
                  description="Suspension parameter studies for DSS rig tests: submit, watch, "
                  "tell rig measurements, export rig test packages.")  # fmt: skip
    app.state.engine = engine
    # SQLite reads run inline in the event loop: one in-process primary-key read (WAL readers
    # never wait for writers) costs less than the hand-over to the thread pool and back. A
    # PostgreSQL read waits for another process (the backend) to be scheduled: in the
    # thread pool, so that the waits of concurrent requests overlap.
    inline = engine.dialect.name == "sqlite"
    app.state.settings = settings

    @app.exception_handler(ApiError)
    async def _api_error(_req, exc: ApiError):
        return JSONResponse({"error": exc.message}, status_code=exc.status)

    @app.exception_handler(RpbError)
    async def _rpb_error(_req, exc: RpbError):
        return JSONResponse({"error": str(exc)}, status_code=400)

    @app.exception_handler(RequestValidationError)
    async def _validation(_req, exc: RequestValidationError):
        e = exc.errors()[0] if exc.errors() else {"loc": (), "msg": "invalid request"}
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
        return JSONResponse({"error": f"request error: {loc or 'body'}: {e.get('msg')}"},
                            status_code=422)  # fmt: skip

    @app.exception_handler(StarletteHTTPException)
    async def _http(_req, exc: StarletteHTTPException):
        return JSONResponse({"error": str(exc.detail)}, status_code=exc.status_code)

    # -- access -----------------------------------------------------------------------------
    async def principal(request: Request) -> Principal:
        if inline:
            return check_token(request)
        return await run_in_threadpool(check_token, request)

    def check_token(request: Request) -> Principal:
        h = request.headers.get("authorization", "")
        tok = h[7:].strip() if h.lower().startswith("bearer ") else None
        p = authenticate(engine, tok)
        if p is None:
            raise unauthorised()
        return p

    def unauthorised() -> ApiError:
        return ApiError(401, "missing, unknown or revoked API token (Authorization: Bearer "
                        "rpbo_...; `rpb-opt token create NAME --data DIR`)")  # fmt: skip

    def own_study(study_id: str, who: Principal) -> dict[str, Any]:
        with engine.connect() as c:
            row = c.execute(sa.select(studies).where(studies.c.id == study_id)).mappings().first()
        if row is None:
            raise ApiError(404, f"study {study_id}: no such study")
        if row["owner"] != who.name and not who.admin:
            raise ApiError(403, f"study {study_id} belongs to another user")
        return dict(row)

    def open_store(row: dict[str, Any]):
        from rpb_opt.search.study import Study

        path = data / row["store"]
        if not path.exists():
            return None
        try:
            return Study.load(path)
        except RpbError:
            return None  # being created by a worker

    def measurement_rows(study_id: str) -> list[dict[str, Any]]:
        with engine.connect() as c:
            rows = c.execute(sa.select(measurements).where(measurements.c.study_id == study_id)
                             .order_by(measurements.c.id)).mappings().all()  # fmt: skip
        return [{**dict(r), "metrics": loads(r["metrics"]), "uncertainty": loads(r["uncertainty"])}
                for r in rows]  # fmt: skip

    summaries: dict[str, tuple[tuple, float, dict[str, Any]]] = {}
    summaries_lock = threading.Lock()
    computing: dict[str, threading.Lock] = {}

    def cached_summary(row: dict[str, Any], state: StoreState) -> dict[str, Any] | None:
        """The store's summary (best trials, Pareto front, optimiser and Sobol results):
        reading every trial, so it is recomputed by one request at a time and, while the
        study runs, at most every SUMMARY_MAX_AGE seconds; the other requests get the
        previous summary meanwhile. Progress counts do not come from here (see
        :func:`store_state`)."""
        ws = worker_summary(row, state)
        if ws is not None:
            return ws
        sid = row["id"]
        with summaries_lock:
            hit = summaries.get(sid)
            lock = computing.setdefault(sid, threading.Lock())
        if hit is not None:
            if hit[0] == state.key:
                return hit[2]
            running = row["status"] in ("queued", "running") and state.status == hit[2].get(
                "status"
            )
            young = time.monotonic() - hit[1] < SUMMARY_MAX_AGE
            if running and (young or not lock.acquire(False)):
                return hit[2]  # fresh enough, or another request is recomputing it
            if not running:
                lock.acquire()  # a finished study's summary is always the final one
        else:
            lock.acquire()  # the first summary of this study: wait for whoever computes it
        return _recompute(row, state, lock)

    def worker_summary(row: dict[str, Any], state: StoreState) -> dict[str, Any] | None:
        """The summary the study's worker wrote (rpb_opt.service.summaries): when it
        describes the store as it is, or, while the study runs, the latest one."""
        ws = read_summary(data / row["store"])
        if ws is None:
            return None
        if ws[0] == state_key_text(state.key):
            return ws[1]
        running = row["status"] in ("queued", "running") and state.status == ws[1].get("status")
        return ws[1] if running else None

    def peek_summary(row: dict[str, Any], state: StoreState) -> dict[str, Any] | None:
        """The cached summary when :func:`cached_summary` would return it without
        computing (None: a recompute is due)."""
        ws = worker_summary(row, state)
        if ws is not None:
            return ws
        with summaries_lock:
            hit = summaries.get(row["id"])
            lock = computing.get(row["id"])
        if hit is None:
            return None
        if hit[0] == state.key:
            return hit[2]
        running = row["status"] in ("queued", "running") and state.status == hit[2].get("status")
        young = time.monotonic() - hit[1] < SUMMARY_MAX_AGE
        if running and (young or (lock is not None and lock.locked())):
            return hit[2]
        return None

    def _recompute(row: dict[str, Any], state: StoreState, lock) -> dict[str, Any] | None:
        from rpb_opt.search.report import summary

        sid = row["id"]
        try:
            with summaries_lock:
                hit = summaries.get(sid)
            if hit is not None and hit[0] == state.key:
                return hit[2]
            st = open_store(row)
            if st is None:
                return None if hit is None else hit[2]
            try:
                s = to_jsonable(summary(st))
            finally:
                st.close()
            with summaries_lock:
                summaries[sid] = (state.key, time.monotonic(), s)
            return s
        finally:
            lock.release()

    def brief(row: dict[str, Any]) -> dict[str, Any]:
        prog = loads(row["progress"], {}) or {}
        return {"id": row["id"], "name": row["name"], "owner": row["owner"],
                "status": row["status"], "error": row["error"], "phase": prog.get("phase"),
                "created_at": row["created_at"], "updated_at": row["updated_at"]}  # fmt: skip

    # -- pages ------------------------------------------------------------------------------
    @app.get("/", include_in_schema=False)
    def _root():
        return RedirectResponse("/ui")

    @app.get("/ui", include_in_schema=False)
    def _ui():
        return FileResponse(STATIC / "index.html", media_type="text/html")

    app.mount("/ui/static", StaticFiles(directory=STATIC), name="static")

    # -- API --------------------------------------------------------------------------------
    @app.get("/v1/health", tags=["service"])
    def health() -> dict:
        with engine.connect() as c:
            c.execute(sa.text("SELECT 1"))
        return {"ok": True, "time": time.time()}

    @app.get("/v1/whoami", tags=["service"])
    def whoami(who: Principal = Depends(principal)) -> dict:
        return {"name": who.name, "admin": who.admin}

    @app.get("/v1/configs", tags=["service"])
    def configs(who: Principal = Depends(principal)) -> dict:
        return {"configs": library_files(roots)}

    @app.post("/v1/studies", status_code=201, tags=["studies"], openapi_extra={
        "requestBody": {"required": True, "content": {
            "application/json": {"schema": {"type": "object"}},
            "application/yaml": {"schema": {"type": "string"}}}},
        "description": "A study config (YAML or JSON, as `rpb-opt study run` reads); model "
        "configs inline (`models.rig.config: {...}`) or a path in the config library.",
    })  # fmt: skip
    async def submit(request: Request, who: Principal = Depends(principal)) -> dict:
        body = await request.body()
        ctype = request.headers.get("content-type")
        return await run_in_threadpool(_submit, body, ctype, who)

    def _submit(body: bytes, ctype: str | None, who: Principal) -> dict:
        raw = parse_body(body, ctype)
        cfg = submission_config(raw, roots)
        with engine.begin() as c:
            n = c.execute(sa.select(sa.func.count()).select_from(studies)
                          .where(studies.c.owner == who.name)).scalar()  # fmt: skip
            if n >= settings.max_studies_per_user and not who.admin:
                raise ApiError(429, f"user {who.name} has {n} studies, the limit per user "
                               f"(serve --max-studies-per-user) is "
                               f"{settings.max_studies_per_user}")  # fmt: skip
            sid = secrets.token_hex(6)
            now = time.time()
            c.execute(studies.insert().values(
                id=sid, owner=who.name, name=cfg.name, config=dumps(cfg.model_dump(mode="json")),
                config_text=body.decode(), store=f"studies/{sid}/{cfg.name}.sqlite",
                status="queued", created_at=now, updated_at=now))  # fmt: skip
            queue.enqueue(c, sid, "run")
        return {"id": sid, "name": cfg.name, "status": "queued",
                "target_size": cfg.target_size()}  # fmt: skip

    @app.get("/v1/studies", tags=["studies"])
    def list_studies(who: Principal = Depends(principal)) -> dict:
        q = sa.select(studies).order_by(studies.c.created_at)
        if not who.admin:
            q = q.where(studies.c.owner == who.name)
        with engine.connect() as c:
            rows = c.execute(q).mappings().all()
        return {"studies": [brief(dict(r)) for r in rows]}

    # -- the status poll -----------------------------------------------------------------
    # Its reads: the token and the study row in one query (a join on two primary keys); the
    # study's jobs and measurement count only when its version changed since this process
    # last read them (every write to them raises it: db.touch).
    read_engine = app.state.read_engine = make_read_engine(settings.database, engine)
    poll_cols = [tokens.c.id, tokens.c.name, tokens.c.salt, tokens.c.hash, tokens.c.admin,
                 tokens.c.revoked_at, *(c.label(f"s_{c.name}") for c in studies.c)]  # fmt: skip
    poll_query = (sa.select(*poll_cols)
                  .select_from(tokens.outerjoin(studies, studies.c.id == sa.bindparam("sid")))
                  .where(tokens.c.id == sa.bindparam("tid")))  # fmt: skip
    poll_extra: dict[str, tuple[int, list[dict[str, Any]], int]] = {}
    job_keys = ("id", "kind", "state", "worker", "attempts", "error", "created_at",
                "started_at", "finished_at")  # fmt: skip

    # PostgreSQL: the rows of the last read are kept until a notification says they changed
    # (rpb_opt.service.notify), so a poll of an unchanged study costs no round trip at all
    inval = None
    if not inline:
        inval = Invalidator(engine.url.render_as_string(hide_password=False)).start()
    app.state.invalidator = inval

    def bearer(authorization: str) -> tuple[int, str]:
        h = authorization or ""
        parsed = parse_token(h[7:].strip() if h.lower().startswith("bearer ") else None)
        if parsed is None:
            raise unauthorised()
        return parsed

    def poll_cached(study_id: str, authorization: str) -> tuple[dict[str, Any], tuple] | None:
        """The poll's rows from the notification-kept cache, or None (not cached)."""
        if inval is None:
            return None
        tid, secret = bearer(authorization)
        t, st = inval.get("token", tid), inval.get("study", study_id)
        if t is None or st is None:
            return None
        who = check_secret(t, secret)
        if who is None:
            raise unauthorised()
        if st[0]["owner"] != who.name and not who.admin:
            raise ApiError(403, f"study {study_id} belongs to another user")
        return st

    token_keys = ("id", "name", "salt", "hash", "admin", "revoked_at")

    def poll_rows(study_id: str, authorization: str) -> tuple[dict[str, Any], tuple]:
        tid, secret = bearer(authorization)

        def read():
            gens = None
            if inval is not None:  # before the read: a write committed during it is seen
                gens = inval.generation("token", tid), inval.generation("study", study_id)
            with read_engine.connect() as c:
                r = c.execute(poll_query, {"sid": study_id, "tid": tid}).mappings().first()
                who = None if r is None else check_secret(r, secret)
                if who is None:
                    raise unauthorised()
                if gens is not None:
                    inval.put("token", tid, {k: r[k] for k in token_keys}, gens[0])
                if r["s_id"] is None:
                    raise ApiError(404, f"study {study_id}: no such study")
                row = {k[2:]: v for k, v in r.items() if k.startswith("s_")}
                hit = poll_extra.get(study_id)
                if hit is None or hit[0] != row["version"]:
                    js = c.execute(sa.select(*(jobs.c[k] for k in job_keys))
                                   .where(jobs.c.study_id == study_id)
                                   .order_by(jobs.c.id)).mappings().all()  # fmt: skip
                    n = c.execute(sa.select(sa.func.count()).select_from(measurements)
                                  .where(measurements.c.study_id == study_id)).scalar()  # fmt: skip
                    hit = (row["version"], [dict(j) for j in js], int(n))
                    poll_extra[study_id] = hit
                if gens is not None:
                    inval.put("study", study_id, (row, hit), gens[1])
                if row["owner"] != who.name and not who.admin:
                    raise ApiError(403, f"study {study_id} belongs to another user")
                return row, hit

        return read_retry(read)

    @app.get("/v1/studies/{study_id}", tags=["studies"], response_class=JSONResponse,
             responses={401: {}, 403: {}, 404: {}})  # fmt: skip
    async def get_study(study_id: str, request: Request):
        """Status, progress per phase, best trials, Pareto front, jobs (needs a bearer token)."""
        auth = request.headers.get("authorization", "")
        hit = poll_cached(study_id, auth)
        if hit is None and not inline:
            return await run_in_threadpool(status_in_thread, study_id, auth)
        # the status poll on SQLite (one primary-key join) or from the cache on PostgreSQL,
        # and two stat calls: inline in the event loop; only a due summary recompute goes to
        # the thread pool
        row, extra = hit or poll_rows(study_id, auth)
        state = store_state(data / row["store"])
        s = None
        if state is not None:
            s = peek_summary(row, state)
            if s is None:
                s = await run_in_threadpool(cached_summary, row, state)
        return status_response(study_id, row, state, s, extra)

    def status_in_thread(study_id: str, auth: str) -> Response:
        row, extra = poll_rows(study_id, auth)
        state = store_state(data / row["store"])
        s = None if state is None else cached_summary(row, state)
        return status_response(study_id, row, state, s, extra)

    bodies: dict[str, tuple[tuple, Any, bytes]] = {}

    def status_response(study_id: str, row: dict[str, Any], state: StoreState | None,
                        s: dict[str, Any] | None, extra: tuple) -> Response:  # fmt: skip
        # the body is a function of the study's version, the store state and the summary
        # (held in the entry, so its id is not reused): encoded once per change
        key = (row["version"], extra[0], None if state is None else state.key, id(s))
        hit = bodies.get(study_id)
        if hit is None or hit[0] != key:
            hit = (key, s, status_body(row, state, s, extra))
            bodies[study_id] = hit
        return Response(hit[2], media_type="application/json")

    def status_body(row: dict[str, Any], state: StoreState | None, s: dict[str, Any] | None,
                    extra: tuple) -> bytes:  # fmt: skip
        cfg = loads(row["config"])
        prog = loads(row["progress"], {}) or {}
        out = brief(row)
        phases: dict[str, Any] = {}
        totals = prog.get("totals", {})
        out["target_size"] = None
        if s is None or state is None:
            phases["sweep"] = {"total": None, "complete": 0, "failed": 0}
            out.update(best={}, pareto=None, optimiser=None, sensitivity=None, failed=0)
        else:
            # counts from the store itself (one indexed query), the rest from the summary
            counts = state.counts
            out["target_size"] = s["target_size"]
            for ph in ("sweep", "sensitivity", "optimise"):
                c = counts.get(ph, {})
                if ph == "sweep" or c or ph in totals:
                    tot = s["target_size"] if ph == "sweep" else totals.get(ph)
                    phases[ph] = {"total": tot, "complete": c.get("complete", 0),
                                  "failed": c.get("failed", 0)}  # fmt: skip
            out.update(best=s["best"], pareto=s["pareto"], optimiser=s["optimiser"],
                       sensitivity=s["sensitivity"], failure_reasons=s["failure_reasons"],
                       failed=sum(c.get("failed", 0) for c in counts.values()),
                       store_status=state.status)  # fmt: skip
        out["progress"] = phases
        out["parameters"] = [p["name"] for p in cfg["space"]]
        out["objectives"] = cfg["objectives"]
        out["metrics"] = _metric_names(cfg)
        out["measured"] = extra[2]
        out["jobs"] = extra[1]
        # JSON-safe already (to_jsonable): skip FastAPI's per-request encoder on the hot path
        return json.dumps(out).encode()

    @app.get("/v1/studies/{study_id}/trials", tags=["studies"])
    def get_trials(study_id: str, offset: int = Query(0, ge=0),
                   limit: int = Query(100, ge=1, le=10_000), phase: str | None = None,
                   status: str | None = None, measured: bool | None = None,
                   who: Principal = Depends(principal)) -> dict:  # fmt: skip
        from rpb_opt.search.report import violation

        row = own_study(study_id, who)
        if phase is not None and phase not in ("sweep", "sensitivity", "optimise"):
            raise ApiError(422, f"phase = {phase!r}: allowed: sweep, sensitivity, optimise")
        if status is not None and status not in ("complete", "failed"):
            raise ApiError(422, f"status = {status!r}: allowed: complete, failed")
        told = rigloop.latest_measurements(measurement_rows(study_id))
        st = open_store(row)
        if st is None:
            return {"total": 0, "offset": offset, "limit": limit, "trials": []}
        try:
            recs = st.storage.trials(phase)
            cfg = st.cfg
        finally:
            st.close()
        if status is not None:
            recs = [r for r in recs if r.status == status]
        if measured is not None:
            recs = [r for r in recs if (r.number in told) == measured]
        page = recs[offset : offset + limit]
        trials = []
        for r in page:
            m = told.get(r.number)
            trials.append({"number": r.number, "phase": r.phase, "status": r.status,
                           "source": r.source, "params": r.params, "metrics": r.metrics,
                           "reason": r.reason, "seed": r.seed, "worker": r.worker,
                           "feasible": r.status == "complete" and violation(cfg, r.metrics) == 0,
                           "measured": None if m is None else {
                               "metrics": m["metrics"], "uncertainty": m["uncertainty"],
                               "notes": m["notes"], "package_id": m["package_id"]}})  # fmt: skip
        return {"total": len(recs), "offset": offset, "limit": limit, "trials": trials}

    @app.get("/v1/studies/{study_id}/pareto", tags=["studies"])
    def get_pareto(study_id: str, who: Principal = Depends(principal)) -> dict:
        from rpb_opt.search.report import pareto_result

        row = own_study(study_id, who)
        st = open_store(row)
        if st is None:
            return {"objectives": [o["metric"] for o in loads(row["config"])["objectives"]],
                    "numbers": [], "values": [], "trials": []}  # fmt: skip
        try:
            res = pareto_result(st)
            by = {r.number: r for r in st.storage.trials()}
        finally:
            st.close()
        res.setdefault("values", [])
        res["trials"] = [{"number": n, "params": by[n].params, "metrics": by[n].metrics}
                         for n in res["numbers"]]  # fmt: skip
        return res

    def _plots(row: dict[str, Any]) -> dict[str, Path]:
        from rpb_opt.search.plots import plot_study

        st = open_store(row)
        if st is None:
            return {}
        try:
            n = st.storage.count()
            key = f"{n}-{row['status']}-{len(measurement_rows(row['id']))}"
            folder = data / "studies" / row["id"] / "plots" / key
            marker = folder / ".done"
            if not marker.exists():
                files = plot_study(st, folder)
                _measurement_plot(st, measurement_rows(row["id"]), folder,
                                  asked_points(row["id"]))  # fmt: skip
                marker.write_text("\n".join(f.name for f in files))
        finally:
            st.close()
        return {p.stem: p for p in sorted(folder.glob("*.png"))}

    @app.get("/v1/studies/{study_id}/plots", tags=["plots"])
    def list_plots(study_id: str, who: Principal = Depends(principal)) -> dict:
        return {"plots": sorted(_plots(own_study(study_id, who)))}

    @app.get("/v1/studies/{study_id}/plots/{name}", tags=["plots"],
             response_class=Response, responses={200: {"content": {"image/png": {}}}})  # fmt: skip
    def get_plot(study_id: str, name: str, who: Principal = Depends(principal)):
        files = _plots(own_study(study_id, who))
        name = name.removesuffix(".png")
        if name not in files:
            raise ApiError(404, f"plot {name!r}: not available; allowed: "
                           f"{', '.join(sorted(files)) or 'none yet'}")  # fmt: skip
        return Response(files[name].read_bytes(), media_type="image/png")

    @app.post("/v1/studies/{study_id}/cancel", tags=["studies"])
    def cancel(study_id: str, who: Principal = Depends(principal)) -> dict:
        own_study(study_id, who)
        with engine.begin() as c:
            n = queue.request_cancel(c, study_id)
        if n == 0:
            raise ApiError(409, f"study {study_id}: nothing queued or running to cancel")
        return {"id": study_id, "cancelled_jobs": n}

    @app.post("/v1/studies/{study_id}/resume", tags=["studies"])
    def resume(study_id: str, who: Principal = Depends(principal)) -> dict:
        own_study(study_id, who)
        with engine.begin() as c:
            open_ = c.execute(sa.select(sa.func.count()).select_from(jobs).where(
                jobs.c.study_id == study_id, jobs.c.state.in_(("queued", "running")),
                jobs.c.cancel_requested.is_(False))).scalar()  # fmt: skip
            if open_:
                raise ApiError(409, f"study {study_id}: already queued or running")
            jid = queue.enqueue(c, study_id, "resume")
        return {"id": study_id, "job": jid, "status": "queued"}

    # -- rig in the loop --------------------------------------------------------------------
    ask_pool: dict[str, Any] = {}
    ask_pool_lock = threading.Lock()

    def ask_executor():
        """One process for the asks' searches (model evaluations off the HTTP server's
        GIL), started on the first ask by a thread that lives as long as the server: the
        process dies with the thread that started it (PR_SET_PDEATHSIG), and the thread
        pool's request threads exit when idle, which an ask job outlives."""
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        from rpb_opt.service.worker import _die_with_parent

        with ask_pool_lock:
            if "pool" not in ask_pool:
                pool = ProcessPoolExecutor(
                    1, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_die_with_parent)  # fmt: skip
                started = threading.Event()

                def keeper() -> None:
                    try:
                        pool.submit(int)  # spawns the process from this thread, at once
                    finally:
                        started.set()
                    threading.Event().wait()

                threading.Thread(target=keeper, daemon=True, name="ask-process").start()
                started.wait()
                ask_pool["pool"] = pool
            return ask_pool["pool"]

    def asked_points(study_id: str) -> dict[int, dict[str, Any]]:
        with engine.connect() as c:
            rows = c.execute(sa.select(asks).where(asks.c.study_id == study_id,
                                                   asks.c.params.is_not(None))
                             .order_by(asks.c.id)).mappings().all()  # fmt: skip
        return {int(r["id"]): {"params": loads(r["params"]), "predicted": loads(r["predicted"]),
                               "corrected": loads(r["corrected"])} for r in rows}  # fmt: skip

    @app.post("/v1/studies/{study_id}/ask", tags=["rig in the loop"])
    def ask(study_id: str, body: AskBody | None = None,
            who: Principal = Depends(principal)) -> dict:  # fmt: skip
        body = body or AskBody()
        row = own_study(study_id, who)
        st = open_store(row)
        if st is None:
            raise ApiError(409, f"study {study_id}: no trials yet")
        st.close()
        if body.source == "new":
            if body.wait:
                return ask_new(study_id, row, body)
            return start_ask_job(study_id, row, body, who)
        st = open_store(row)
        told = rigloop.latest_measurements(measurement_rows(study_id))
        with engine.connect() as c:
            asked = {int(r[0]) for r in c.execute(sa.select(asks.c.trial).where(
                asks.c.study_id == study_id, asks.c.trial.is_not(None)))}  # fmt: skip
        try:
            props = rigloop.propose(st, told, asked, body.n)
        finally:
            st.close()
        now = time.time()
        with engine.begin() as c:
            for p in props:
                c.execute(asks.insert().values(study_id=study_id, trial=p["trial"],
                                               created_at=now))  # fmt: skip
        return {"id": study_id, "source": "trials", "told": len(told), "proposals": props}

    def search_args(study_id: str, row: dict[str, Any], body: AskBody) -> tuple:
        """The arguments of :func:`rigloop.propose_new_in_store` for an ask (the blocking
        and the asynchronous ask run the same search on the same inputs)."""
        return (rigloop.propose_new_in_store, str(data / row["store"]),
                measurement_rows(study_id), asked_points(study_id), body.n, body.budget,
                body.exploration)  # fmt: skip

    def ask_new(study_id: str, row: dict[str, Any], body: AskBody) -> dict:
        fut = ask_executor().submit(*search_args(study_id, row, body))
        res = fut.result(timeout=900)
        return store_proposals(study_id, res)

    def store_proposals(study_id: str, res: dict[str, Any]) -> dict:
        """Store a search's proposals as asks; the ask answer (ask ids and tell paths)."""
        now = time.time()
        with engine.begin() as c:
            for p in res["proposals"]:
                aid = c.execute(asks.insert().values(
                    study_id=study_id, trial=None, params=dumps(p["params"]),
                    predicted=dumps(to_jsonable(p["predicted"])), corrected=dumps(p["corrected"]),
                    created_at=now)).inserted_primary_key[0]  # fmt: skip
                p["ask"] = int(aid)
                p["tell"] = f"/v1/studies/{study_id}/asks/{int(aid)}/tell"
        return {"id": study_id, "source": "new", **to_jsonable(res)}

    # -- asynchronous asks: one job per search, its files in DATA/ask-jobs/<job>/ (any HTTP
    # process of the server answers for any job); jobs live while the server runs
    jobs_dir = data / "ask-jobs"
    job_threads: dict[str, threading.Thread] = {}  # this process's jobs
    job_lock = threading.Lock()
    host = socket.gethostname()
    keep_jobs = 24 * 3600.0  # s a finished job's status is kept

    def job_url(study_id: str, job: str) -> str:
        return f"/v1/studies/{study_id}/ask-jobs/{job}"

    def orphaned(info: dict[str, Any]) -> bool:
        """The job's server process (on this host) is gone, or it is this process and
        does not know the job (a restarted server with the same pid)."""
        if info.get("host") != host:
            return False
        if info["pid"] == os.getpid():
            return info["id"] not in job_threads
        try:
            os.kill(info["pid"], 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False

    def job_status(ch: rigloop.AskChannel, info: dict[str, Any]) -> dict[str, Any]:
        prog, res = ch.progress(), ch.result()
        out = {"job": info["id"], "id": info["study"], "status": "running",
               "evaluations": prog["evaluations"], "budget": info["budget"],
               "planned": prog["planned"], "n": info["n"], "exploration": info["exploration"],
               "cancel_requested": ch.decision() == "cancel", "created_at": info["created_at"],
               "finished_at": None, "status_url": job_url(info["study"], info["id"])}  # fmt: skip
        if res is not None:
            out.update({k: v for k, v in res.items() if v is not None})
        elif orphaned(info):
            out.update(status="failed", error="the server stopped before the search finished")
        return out

    def job_channel(study_id: str, job: str) -> tuple[rigloop.AskChannel, dict[str, Any]]:
        info = None
        if len(job) == 16 and all(ch in "0123456789abcdef" for ch in job):
            ch = rigloop.AskChannel(jobs_dir / job)
            info = ch.job()
        if info is None or info["study"] != study_id:
            raise ApiError(404, f"ask job {job}: no such ask job of study {study_id}")
        return ch, info

    def other_jobs(study_id: str) -> list[tuple[rigloop.AskChannel, dict[str, Any]]]:
        out = []
        for folder in sorted(jobs_dir.glob("*")) if jobs_dir.exists() else []:
            ch = rigloop.AskChannel(folder)
            info = ch.job()
            if info is None:
                continue
            finished = ch.result() is not None or orphaned(info)
            if finished and time.time() - info["created_at"] > keep_jobs:
                import shutil

                shutil.rmtree(folder, ignore_errors=True)
            elif not finished and info["study"] == study_id:
                out.append((ch, info))
        return out

    def start_ask_job(study_id: str, row: dict[str, Any], body: AskBody,
                      who: Principal) -> JSONResponse:  # fmt: skip
        with job_lock:
            running = other_jobs(study_id)
            if running:
                # it would propose the same sets: the asks it stores are not seen yet
                j = running[0][1]["id"]
                raise ApiError(409, f"study {study_id}: ask job {j} is still running (GET "
                               f"{job_url(study_id, j)}; DELETE it to cancel)")  # fmt: skip
            job = secrets.token_hex(8)
            folder = jobs_dir / job
            folder.mkdir(parents=True)
            ch = rigloop.AskChannel(folder)
            info = {"id": job, "study": study_id, "by": who.name, "n": body.n,
                    "budget": body.budget, "exploration": body.exploration,
                    "created_at": time.time(), "host": host, "pid": os.getpid()}  # fmt: skip
            ch.write_job(info)
            fut = ask_executor().submit(*search_args(study_id, row, body), str(folder))
            t = threading.Thread(target=finish_ask_job, args=(study_id, ch, fut), daemon=True,
                                 name=f"ask-job-{job}")  # fmt: skip
            job_threads[job] = t
            t.start()
        return JSONResponse(job_status(ch, info), status_code=202,
                            headers={"location": job_url(study_id, job)})  # fmt: skip

    def finish_ask_job(study_id: str, ch: rigloop.AskChannel, fut) -> None:
        """Wait for the job's search; store its proposals unless it was cancelled (the
        first decision of cancel and store wins, so a job is never both)."""

        def failed(e: BaseException) -> None:
            line = (str(e).strip().splitlines() or [type(e).__name__])[0]
            ch.write_result({"status": "failed", "error": line, "finished_at": time.time()})

        try:
            res = fut.result(timeout=900)
        except BaseException as e:  # the search failed, timed out or its process died
            failed(e)
            return
        done = {"evaluations": res["evaluations"], "planned": res.get("planned")}
        if res.get("cancelled") or ch.decide("store") == "cancel":
            ch.write_result({"status": "cancelled", **done, "finished_at": time.time()})
            return
        try:
            out = store_proposals(study_id, res)
        except BaseException as e:
            failed(e)
            return
        ch.write_result({"status": "done", **done, "result": json.loads(dumps(out)),
                         "finished_at": time.time()})  # fmt: skip

    @app.get("/v1/studies/{study_id}/ask-jobs/{job}", tags=["rig in the loop"])
    def get_ask_job(study_id: str, job: str, who: Principal = Depends(principal)) -> dict:
        """An asynchronous ask (``wait: false``): running with the model evaluations done
        so far, then done (with the proposals, as the blocking ask answers them),
        cancelled or failed."""
        own_study(study_id, who)
        return job_status(*job_channel(study_id, job))

    @app.delete("/v1/studies/{study_id}/ask-jobs/{job}", tags=["rig in the loop"])
    def cancel_ask_job(study_id: str, job: str, who: Principal = Depends(principal)):
        """Cancel a running asynchronous ask: its search stops after the current batch of
        model evaluations and nothing is stored (409 once it is finished)."""
        own_study(study_id, who)
        ch, info = job_channel(study_id, job)
        st = job_status(ch, info)
        if st["status"] != "running":
            raise ApiError(409, f"ask job {job}: already {st['status']}, nothing to cancel")
        if ch.decide("cancel") != "cancel":
            raise ApiError(409, f"ask job {job}: the search is done, its proposals are being "
                           "stored")  # fmt: skip
        t0 = time.monotonic()
        while ch.result() is None and time.monotonic() - t0 < 10.0 and not orphaned(info):
            time.sleep(0.05)  # the search stops after its current batch
        st = job_status(ch, info)
        return JSONResponse(st, status_code=202 if st["status"] == "running" else 200)

    def check_tell(row: dict[str, Any], body: TellBody) -> None:
        import math

        allowed = _metric_names(loads(row["config"]))
        if not body.metrics:
            raise ApiError(422, "metrics = {}: give at least one measured metric")
        for k, v in {**body.metrics, **body.uncertainty}.items():
            if k not in allowed:
                raise ApiError(422, f"config error: metrics.{k} = {v!r}: unknown metric of "
                               f"this study; allowed: {', '.join(allowed)}")  # fmt: skip
            if not math.isfinite(v):
                raise ApiError(422, f"metrics.{k} = {v!r}: must be finite")
        for k, v in body.uncertainty.items():
            if v < 0:
                raise ApiError(422, f"uncertainty.{k} = {v!r}: must be >= 0")

    @app.post("/v1/studies/{study_id}/asks/{ask_id}/tell", status_code=201,
              tags=["rig in the loop"])  # fmt: skip
    def tell_ask(study_id: str, ask_id: int, body: TellBody,
                 who: Principal = Depends(principal)) -> dict:  # fmt: skip
        """What the rig measured for a new parameter set proposed by an ask."""
        row = own_study(study_id, who)
        check_tell(row, body)
        if ask_id not in asked_points(study_id):
            raise ApiError(404, f"ask {ask_id}: no such new-point ask in study {study_id}")
        with engine.begin() as c:
            mid = c.execute(measurements.insert().values(
                study_id=study_id, trial=None, ask_id=ask_id, metrics=dumps(body.metrics),
                uncertainty=dumps(body.uncertainty), notes=body.notes,
                package_id=body.package_id, told_by=who.name,
                created_at=time.time())).inserted_primary_key[0]  # fmt: skip
            touch(c, study_id)
        return {"id": study_id, "ask": ask_id, "measurement": int(mid)}

    @app.post("/v1/studies/{study_id}/trials/{number}/tell", status_code=201,
              tags=["rig in the loop"])  # fmt: skip
    def tell(study_id: str, number: int, body: TellBody,
             who: Principal = Depends(principal)) -> dict:  # fmt: skip
        row = own_study(study_id, who)
        check_tell(row, body)
        st = open_store(row)
        if st is None:
            raise ApiError(404, f"trial {number}: study {study_id} has no trials yet")
        try:
            if number not in st.storage.numbers():
                raise ApiError(404, f"trial {number}: no such trial in study {study_id}")
        finally:
            st.close()
        with engine.begin() as c:
            mid = c.execute(measurements.insert().values(
                study_id=study_id, trial=number, metrics=dumps(body.metrics),
                uncertainty=dumps(body.uncertainty), notes=body.notes,
                package_id=body.package_id, told_by=who.name,
                created_at=time.time())).inserted_primary_key[0]  # fmt: skip
            touch(c, study_id)
        return {"id": study_id, "trial": number, "measurement": int(mid)}

    @app.get("/v1/studies/{study_id}/asks", tags=["rig in the loop"])
    def get_asks(study_id: str, who: Principal = Depends(principal)) -> dict:
        """Every parameter set an ask proposed, oldest first: its parameters, the model's
        prediction (and the corrected values of a new set), pending or told, and once told
        the latest measurement against the prediction per metric."""
        row = own_study(study_id, who)
        with engine.connect() as c:
            rows = c.execute(sa.select(asks).where(asks.c.study_id == study_id)
                             .order_by(asks.c.id)).mappings().all()  # fmt: skip
        meas = measurement_rows(study_id)
        asked = asked_points(study_id)
        st = open_store(row)
        if st is None:
            return {"asks": []}
        try:
            by_num = {r.number: r for r in st.storage.trials()}
            comp = rigloop.comparison(st, meas, asked)
        finally:
            st.close()
        by_ask = {c["ask"]: c for c in comp if c["ask"] is not None}
        by_trial = {c["trial"]: c for c in comp if c["trial"] is not None}  # newest wins
        out = []
        for a in rows:
            if a["trial"] is not None:
                rec = by_num.get(int(a["trial"]))
                params = None if rec is None else rec.params
                predicted = None if rec is None else rec.metrics
                told = by_trial.get(int(a["trial"]))
                tell = f"/v1/studies/{study_id}/trials/{int(a['trial'])}/tell"
            else:
                params, predicted = loads(a["params"]), loads(a["predicted"])
                told = by_ask.get(int(a["id"]))
                tell = f"/v1/studies/{study_id}/asks/{int(a['id'])}/tell"
            out.append({"ask": int(a["id"]), "trial": a["trial"], "params": params,
                        "predicted": predicted, "corrected": loads(a["corrected"]),
                        "status": "pending" if told is None else "told",
                        "measurement": told, "tell": tell,
                        "created_at": a["created_at"]})  # fmt: skip
        return {"asks": out}

    @app.get("/v1/studies/{study_id}/measurements", tags=["rig in the loop"])
    def get_measurements(study_id: str, who: Principal = Depends(principal)) -> dict:
        row = own_study(study_id, who)
        st = open_store(row)
        if st is None:
            return {"measurements": []}
        try:
            return {"measurements": rigloop.comparison(st, measurement_rows(study_id),
                                                       asked_points(study_id))}  # fmt: skip
        finally:
            st.close()

    # -- exports ----------------------------------------------------------------------------
    @app.post("/v1/studies/{study_id}/export", status_code=201, tags=["exports"])
    def export(study_id: str, body: ExportBody | None = None,
               who: Principal = Depends(principal)) -> dict:  # fmt: skip
        from rpb_opt.export.package import export_trial

        body = body or ExportBody()
        row = own_study(study_id, who)
        store = data / row["store"]
        if open_store(row) is None:
            raise ApiError(409, f"study {study_id}: no trials yet")
        eid = secrets.token_hex(8)
        folder = data / "exports" / eid
        res = export_trial(store, trial=body.trial, objective=body.objective,
                           out=folder / "package.json", c_dir=folder,
                           allow_uncertified=body.allow_uncertified, robust=body.robust,
                           method=body.synthesis)  # fmt: skip
        res["package"] = Path(res["package"]).name
        res["c_files"] = [Path(f).name for f in res["c_files"]]
        with engine.begin() as c:
            c.execute(exports.insert().values(
                id=eid, study_id=study_id, owner=row["owner"], trial=res["trial"],
                objective=res["objective"], path=f"exports/{eid}", checksum=res["checksum"],
                certified=bool(res["certified"]), created_at=time.time()))  # fmt: skip
        return {"id": eid, "download": f"/v1/exports/{eid}", **res}

    @app.get("/v1/exports/{export_id}", tags=["exports"], response_class=Response,
             responses={200: {"content": {"application/gzip": {}}}})  # fmt: skip
    def get_export(export_id: str, who: Principal = Depends(principal)):
        with engine.connect() as c:
            row = c.execute(sa.select(exports).where(exports.c.id == export_id)).mappings().first()
        if row is None:
            raise ApiError(404, f"export {export_id}: no such export")
        if row["owner"] != who.name and not who.admin:
            raise ApiError(403, f"export {export_id} belongs to another user")
        folder = data / row["path"]
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            for f in sorted(folder.iterdir()):
                if f.is_file() and not f.name.startswith("."):
                    tar.add(f, arcname=f"{export_id}/{f.name}")
        disp = f'attachment; filename="rpb-opt-export-{export_id}.tar.gz"'
        return Response(buf.getvalue(), media_type="application/gzip",
                        headers={"content-disposition": disp})  # fmt: skip

    return app


_STATES: dict[str, tuple[tuple, StoreState]] = {}
_STATES_LOCK = threading.Lock()


def _file_key(path: Path) -> tuple | None:
    """(mtime, size) of the store and its write-ahead log: every commit changes one."""
    out: list = []
    for p in (str(path), f"{path}-wal"):
        try:
            st = os.stat(p)
        except FileNotFoundError:
            if not out:
                return None
            out.append(None)
            continue
        out.append((st.st_mtime_ns, st.st_size, st.st_ino))
    return tuple(out)


def store_state(path: Path) -> StoreState | None:
    """The :class:`StoreState` of a study store through a read-only connection, reused
    while neither the store file nor its write-ahead log changed (two ``stat`` calls per
    status poll); None when it is missing or not yet initialised."""
    fk = _file_key(path)
    if fk is None:
        return None
    with _STATES_LOCK:
        hit = _STATES.get(str(path))
    if hit is not None and hit[0] == fk:
        return hit[1]
    st = _read_store_state(path)
    if st is not None:
        with _STATES_LOCK:
            _STATES[str(path)] = (fk, st)
    return st


def store_fingerprint(path: Path) -> tuple | None:
    """A key that changes whenever the store's trials, status or results change."""
    st = store_state(path)
    return None if st is None else st.key


def _metric_names(cfg: dict[str, Any]) -> list[str]:
    names = [o["metric"] for o in cfg["objectives"]]
    names += [c["metric"] for c in cfg.get("constraints", [])]
    names += list(cfg.get("record", []))
    return list(dict.fromkeys(names))


def _measurement_plot(study, rows: list[dict[str, Any]], folder: Path,
                      asked: dict[int, dict[str, Any]] | None = None) -> Path | None:  # fmt: skip
    """prediction_vs_measurement.png: measured against predicted per metric, 1:1 line,
    error bars of the standard uncertainty."""
    if not rows:
        return None
    import matplotlib.figure

    comp = rigloop.comparison(study, rows, asked)
    names = sorted({k for c in comp for k in c["metrics"]})
    fig = matplotlib.figure.Figure(figsize=(4.2 * len(names), 4.0))
    for i, k in enumerate(names):
        ax = fig.add_subplot(1, len(names), i + 1)
        pts = [c["metrics"][k] for c in comp if k in c["metrics"]
               and c["metrics"][k]["predicted"] is not None]  # fmt: skip
        x = [p["predicted"] for p in pts]
        y = [p["measured"] for p in pts]
        e = [p["uncertainty"] or 0.0 for p in pts]
        ax.errorbar(x, y, yerr=e, fmt="o", capsize=3)
        lo, hi = min(x + y), max(x + y)
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="measured = predicted")
        ax.set_xlabel(f"{k} predicted")
        ax.set_ylabel(f"{k} measured")
        ax.legend(fontsize=7)
    path = folder / "prediction_vs_measurement.png"
    fig.savefig(path, format="png", dpi=100, bbox_inches="tight")
    return path
