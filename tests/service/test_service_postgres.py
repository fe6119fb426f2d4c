"""The service on a real PostgreSQL server (a temporary cluster from Debian's binaries):
Alembic migrations, the job claim raced by many processes, and a server SIGKILLed and
restarted on PostgreSQL with no lost or repeated trial."""

from __future__ import annotations

import multiprocessing as mp

import pytest
import sqlalchemy as sa
from test_service_faults import run_faults

from rpb_opt.service import queue
from rpb_opt.service.db import jobs, make_engine, migrate, studies
from rpb_opt.service.testing import claim_all


def test_migrations_create_the_schema(pg):
    eng = make_engine(pg.url)
    assert migrate(eng) == "0003"
    assert migrate(eng) == "0003"  # idempotent
    insp = sa.inspect(eng)
    assert {"tokens", "studies", "jobs", "measurements", "asks", "exports",
            "alembic_version"} <= set(insp.get_table_names())  # fmt: skip
    assert eng.dialect.name == "postgresql"
    eng.dispose()


def test_each_job_is_claimed_once_by_racing_processes(pg):
    eng = make_engine(pg.url)
    migrate(eng)
    n_jobs = 200
    with eng.begin() as c:
        c.execute(studies.insert().values(id="race", owner="t", name="race", config="{}",
                                          store="x", status="queued", created_at=0.0,
                                          updated_at=0.0))  # fmt: skip
        for _ in range(n_jobs):
            queue.enqueue(c, "race", "run")
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=claim_all, args=(pg.url, f"w{i}", out)) for i in range(6)]
    for p in procs:
        p.start()
    claimed = [j for _ in procs for j in out.get(timeout=120)]
    for p in procs:
        p.join(timeout=30)
    assert len(claimed) == n_jobs and len(set(claimed)) == n_jobs
    with eng.connect() as c:
        rows = c.execute(sa.select(jobs.c.state, jobs.c.attempts)
                         .where(jobs.c.study_id == "race")).all()  # fmt: skip
    assert all(r.state == "running" and r.attempts == 1 for r in rows)
    eng.dispose()


@pytest.mark.slow
def test_server_kill_on_postgresql(pg, tmp_path):
    run_faults(tmp_path, pg.url, worker_kill=False)


@pytest.mark.slow
def test_two_servers_share_one_postgresql_database(pg, tmp_path):
    """Two servers (one worker each) on one database and data folder: studies submitted to
    either are run by whichever worker claims them, each exactly as the serial run."""
    from test_service_api import Api, reference_store, wait_done

    from rpb_opt.service.auth import create_token
    from rpb_opt.service.testing import ServerProcess, tiny_study

    eng = make_engine(pg.url)
    migrate(eng)
    tok = create_token(eng, "alice")[1]
    cfg = tiny_study(name="shared", size=32, chunk=4)
    ref = reference_store(tmp_path, cfg)
    data = tmp_path / "data"
    servers = [ServerProcess(data, pg.url, workers=1).start() for _ in range(2)]
    try:
        apis = [Api(s.url, tok) for s in servers]
        ids = [apis[k % 2].post("/v1/studies", json={**cfg, "name": f"shared{k}"}).json()["id"]
               for k in range(4)]  # fmt: skip
        want = {r.number: (r.params, r.metrics) for r in ref.storage.trials()}
        workers = set()
        for k, sid in enumerate(ids):
            s = wait_done(apis[(k + 1) % 2], sid, 180)  # read through the other server
            assert s["status"] == "complete"
            workers |= {j["worker"] for j in s["jobs"]}
            rows = apis[k % 2].get(f"/v1/studies/{sid}/trials").json()["trials"]
            assert {t["number"]: (t["params"], t["metrics"]) for t in rows} == want
        pids = {int(w.rsplit(":", 1)[1]) for w in workers}
        assert pids <= set(servers[0].worker_pids()) | set(servers[1].worker_pids())
    finally:
        for s in servers:
            s.stop()
        ref.close()
        eng.dispose()
