"""The status poll's reads on a real PostgreSQL server: token and study in one joined query,
then nothing from the database until a write (another process's job, a tell, a revocation)
notifies the server; every write is seen by the next poll once its notification arrived,
and a revoked token is refused."""

from __future__ import annotations

import asyncio
import time

import httpx
import sqlalchemy as sa

from rpb_opt.service import queue
from rpb_opt.service.app import BodyLimit, Settings, create_app
from rpb_opt.service.auth import create_token, revoke_tokens
from rpb_opt.service.db import make_engine, migrate, studies
from rpb_opt.service.library import default_library
from rpb_opt.service.testing import tiny_study


def test_poll_is_served_from_the_notified_cache(pg, tmp_path):
    writer = make_engine(pg.url)  # another process's view: the workers, the CLI
    migrate(writer)
    tid, tok = create_token(writer, "alice")
    _, other = create_token(writer, "bob")
    app = create_app(Settings(tmp_path, pg.url, default_library()))
    inval = app.state.invalidator
    stmts: list[str] = []
    sa.event.listen(app.state.read_engine, "before_cursor_execute",
                    lambda *a: stmts.append(a[2]))  # fmt: skip

    async def main():
        transport = httpx.ASGITransport(BodyLimit(app, 10**6))
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            hdr = {"authorization": f"Bearer {tok}"}
            t0 = time.monotonic()
            while not inval.listening.is_set():
                assert time.monotonic() - t0 < 30, "the notification listener did not start"
                await asyncio.sleep(0.05)
            n0 = inval.notifications
            sid = (await c.post("/v1/studies", json=tiny_study(), headers=hdr)).json()["id"]
            # the submission's own notifications arrive asynchronously: wait for them (and
            # for quiet), else one of them may drop the cache between the polls below
            t0, seen, quiet = time.monotonic(), n0, time.monotonic()
            while inval.notifications == n0 or time.monotonic() - quiet < 0.3:
                assert time.monotonic() - t0 < 10, "the submission was not notified"
                if inval.notifications != seen:
                    seen, quiet = inval.notifications, time.monotonic()
                await asyncio.sleep(0.02)

            async def status(headers=hdr):
                return await c.get(f"/v1/studies/{sid}", headers=headers)

            async def until(pred, what):
                t0 = time.monotonic()
                while time.monotonic() - t0 < 10:
                    r = await status()
                    if pred(r):
                        return r
                    await asyncio.sleep(0.02)
                raise AssertionError(f"the poll did not see {what} within 10 s")

            first = (await status()).json()
            assert first["status"] == "queued" and len(first["jobs"]) == 1
            stmts.clear()
            for _ in range(5):
                assert (await status()).json() == first
            assert stmts == []  # no database round trip while nothing changed
            # another user: 403 from the cached study row; a bad secret: 401
            assert (await status({"authorization": f"Bearer {other}"})).status_code == 403
            bad = f"rpbo_{tid}_" + "x" * 43
            assert (await status({"authorization": f"Bearer {bad}"})).status_code == 401
            # a worker in another process claims the job: seen after its notification
            n0 = inval.notifications
            lease = queue.claim(writer, "w1", ttl=60.0)
            assert lease is not None and lease.study_id == sid
            r = await until(lambda r: r.json()["status"] == "running", "the claim")
            assert inval.notifications > n0
            assert r.json()["jobs"][0]["worker"] == "w1"
            assert len(stmts) >= 1  # re-read once after the notification
            # a heartbeat's progress and a cancel request
            queue.heartbeat(writer, lease, 60.0, '{"phase": "sweep"}')
            await until(lambda r: r.json()["phase"] == "sweep", "the heartbeat")
            with writer.begin() as conn:
                assert queue.request_cancel(conn, sid) == 1
            queue.finish(writer, lease, "cancelled", "cancelled")
            await until(lambda r: r.json()["status"] == "cancelled", "the cancel")
            with writer.connect() as conn:
                version = conn.execute(sa.select(studies.c.version)
                                       .where(studies.c.id == sid)).scalar()  # fmt: skip
            assert version >= 4  # enqueue, claim, heartbeat, cancel request, finish
            # a revocation (the CLI's function, another connection): 401 once notified
            revoke_tokens(writer, "alice")
            t0 = time.monotonic()
            while (await status()).status_code != 401:
                assert time.monotonic() - t0 < 10, "the revoked token still works"
                await asyncio.sleep(0.02)

    try:
        asyncio.run(main())
    finally:
        inval.stop()
        writer.dispose()
