"""Asynchronous asks over real HTTP (``wait: false``): a job whose progress is the model
evaluations the search has made, its result the same proposals as the blocking ask on the
same inputs, cancellation mid-way with nothing stored, and the access rules. Two copies of
one study (same config, same seed) give the blocking and the asynchronous ask the same
inputs; the progress numbers are checked against the model evaluations counted at the
model itself."""

from __future__ import annotations

import time

import pytest
from test_service_api import Api, new_token, quick_token, wait_done

from rpb_opt.service import rigloop
from rpb_opt.service.testing import ServerProcess, tiny_study

POPSIZE = 40  # x 2 free parameters: one generation is 80 model evaluations


def slow_study(name: str) -> dict:
    """The tiny two-objective study (three weighted sums) with a population of 80 and a
    convergence tolerance so small that every search runs its whole generation budget."""
    cfg = tiny_study(name=name, size=32, chunk=8)
    cfg["optimiser"].update(popsize=POPSIZE, tol=1e-12)
    return cfg


def planned(budget: int, searches: int = 3, d: int = 2) -> int:
    """The most model evaluations of the ask's searches (differential evolution evaluates
    its popsize * d members at the start and once per generation)."""
    per = budget // searches
    gens = max(1, per // (POPSIZE * d) - 1)
    return searches * POPSIZE * d * (gens + 1)


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    data = tmp_path_factory.mktemp("askjobs") / "data"
    tokens = {"alice": new_token(data, "alice")}
    tokens["bob"] = quick_token(data, "bob")
    srv = ServerProcess(data, workers=2).start()
    try:
        alice = Api(srv.url, tokens["alice"])
        ids = [alice.post("/v1/studies", json=slow_study("ask_jobs")).json()["id"]
               for _ in range(2)]  # fmt: skip
        for sid in ids:
            assert wait_done(alice, sid, 300)["status"] == "complete"
        yield {"srv": srv, "alice": alice, "bob": Api(srv.url, tokens["bob"]), "ids": ids,
               "data": data}  # fmt: skip
    finally:
        srv.stop()


def poll(api: Api, url: str, timeout: float = 300.0) -> tuple[dict, list[int]]:
    """The job's last status and the evaluations seen while it ran."""
    seen: list[int] = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = api.get(url).json()
        if st["status"] != "running":
            return st, seen
        seen.append(st["evaluations"])
        time.sleep(0.03)
    raise TimeoutError(f"ask job {url} still running after {timeout} s")


def same_trials(api: Api, a: str, b: str) -> None:
    ta = api.get(f"/v1/studies/{a}/trials", params={"limit": 1000}).json()["trials"]
    tb = api.get(f"/v1/studies/{b}/trials", params={"limit": 1000}).json()["trials"]
    key = [(t["number"], t["params"], t["metrics"], t["status"]) for t in ta]
    assert key == [(t["number"], t["params"], t["metrics"], t["status"]) for t in tb]
    assert len(ta) == 32


def test_async_ask_equals_the_blocking_one(service):
    api, (a, b) = service["alice"], service["ids"]
    same_trials(api, a, b)  # the two copies: the same inputs for both asks
    # the same rig measurement told on both, so that the correction model takes part
    t0 = api.get(f"/v1/studies/{a}/trials", params={"limit": 3}).json()["trials"]
    for sid in (a, b):
        for t in t0:
            m = {k: 1.2 * t["metrics"][k] for k in ("sync_error_rms", "actuator_noise_rms")}
            r = api.post(f"/v1/studies/{sid}/trials/{t['number']}/tell",
                         json={"metrics": m, "uncertainty": {"sync_error_rms": 1e-8}})  # fmt: skip
            assert r.status_code == 201, r.text
    body = {"n": 3, "source": "new", "budget": 3000, "exploration": 0.5}
    r = api.post(f"/v1/studies/{a}/ask", json={**body, "wait": False})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["status"] == "running" and job["budget"] == 3000 and job["n"] == 3
    assert job["status_url"] == f"/v1/studies/{a}/ask-jobs/{job['job']}"
    assert r.headers["location"] == job["status_url"]
    # a second asynchronous ask of the study while this one runs would propose the same
    # sets: refused
    again = api.post(f"/v1/studies/{a}/ask", json={**body, "wait": False})
    assert again.status_code == 409 and job["job"] in again.json()["error"]
    st, seen = poll(api, job["status_url"])
    assert st["status"] == "done", st
    # progress from the search: non-decreasing whole generations of 80 evaluations, at
    # least three different values strictly between 0 and the end
    assert seen == sorted(seen)
    assert all(k % (2 * POPSIZE) == 0 for k in seen)
    mid = sorted({k for k in seen if 0 < k < st["evaluations"]})
    assert len(mid) >= 3, seen
    res = st["result"]
    assert st["evaluations"] == res["evaluations"] == sum(s["evaluations"] for s in res["searches"])
    # tol 1e-12: no search converged early, so the search made every planned evaluation
    assert st["planned"] == planned(3000) == 2880 == st["evaluations"]
    # the blocking ask (the default) on the copy: the same proposals, numbers and all
    blocking = api.post(f"/v1/studies/{b}/ask", json=body)
    assert blocking.status_code == 200, blocking.text
    blk = blocking.json()
    assert res["id"] == a and blk["id"] == b and res["source"] == blk["source"] == "new"
    drop = ("ask", "tell")
    assert len(res["proposals"]) == len(blk["proposals"]) == 3
    for p, q in zip(res["proposals"], blk["proposals"], strict=True):
        assert {k: v for k, v in p.items() if k not in drop} == {
            k: v for k, v in q.items() if k not in drop}  # fmt: skip
    assert {k: v for k, v in res.items() if k not in ("id", "proposals")} == {
        k: v for k, v in blk.items() if k not in ("id", "proposals")}  # fmt: skip
    assert res["told"] == 3 and res["correction"]["sync_error_rms"]["told"] == 3
    # the job's proposals are stored asks of its study with their tell paths
    listed = api.get(f"/v1/studies/{a}/asks").json()["asks"]
    assert [x["ask"] for x in listed] == [p["ask"] for p in res["proposals"]]
    for x, p in zip(listed, res["proposals"], strict=True):
        assert x["params"] == p["params"] and x["status"] == "pending"
        assert p["tell"] == f"/v1/studies/{a}/asks/{p['ask']}/tell"
    # a finished job cannot be cancelled; its status stays
    d = api.delete(job["status_url"])
    assert d.status_code == 409 and "already done" in d.json()["error"]
    assert api.get(job["status_url"]).json()["result"] == res


def test_async_ask_cancelled_midway_stores_nothing(service):
    api, bob, (a, b) = service["alice"], service["bob"], service["ids"]
    before = api.get(f"/v1/studies/{a}/asks").json()["asks"]
    r = api.post(f"/v1/studies/{a}/ask", json={"n": 2, "budget": 5000, "wait": False})
    assert r.status_code == 202, r.text
    url = r.json()["status_url"]
    # another user's token: 403 for the status and the cancel, the job runs on
    assert bob.get(url).status_code == 403
    assert bob.delete(url).status_code == 403
    t0 = time.monotonic()
    while (st := api.get(url).json())["evaluations"] < 4 * 2 * POPSIZE:
        assert st["status"] == "running" and time.monotonic() - t0 < 300
        time.sleep(0.02)
    d = api.delete(url)
    assert d.status_code == 200, d.text
    out = d.json()
    assert out["status"] == "cancelled" and out["cancel_requested"] is True
    k = out["evaluations"]
    # stopped mid-way, after a whole generation, at or after the cancel request
    assert st["evaluations"] <= k < planned(5000) == 4800
    assert k % (2 * POPSIZE) == 0
    st = api.get(url).json()
    assert st["status"] == "cancelled" and st["evaluations"] == k and "result" not in st
    assert api.get(f"/v1/studies/{a}/asks").json()["asks"] == before  # nothing stored
    again = api.delete(url)
    assert again.status_code == 409 and "already cancelled" in again.json()["error"]
    # unknown jobs, and a job asked through another study's path: 404
    for bad in ("0123456789abcdef", "nojob", "..%2F..%2Fservice.sqlite"):
        assert api.get(f"/v1/studies/{a}/ask-jobs/{bad}").status_code == 404
        assert api.delete(f"/v1/studies/{a}/ask-jobs/{bad}").status_code == 404
    job = url.rsplit("/", 1)[1]
    assert api.get(f"/v1/studies/{b}/ask-jobs/{job}").status_code == 404
    assert api.get(f"/v1/studies/nosuchstudy/ask-jobs/{job}").status_code == 404
    # the next asynchronous ask runs (the cancelled one no longer blocks it) and stores
    r = api.post(f"/v1/studies/{a}/ask", json={"n": 1, "budget": 500, "wait": False})
    assert r.status_code == 202
    st, _ = poll(api, r.json()["status_url"])
    assert st["status"] == "done" and len(st["result"]["proposals"]) == 1
    after = api.get(f"/v1/studies/{a}/asks").json()["asks"]
    assert [x["ask"] for x in after] == [x["ask"] for x in before] + [
        st["result"]["proposals"][0]["ask"]]  # fmt: skip
    # source "trials" is instant: answered at once, whatever wait says
    r = api.post(f"/v1/studies/{a}/ask", json={"n": 1, "source": "trials", "wait": False})
    assert r.status_code == 200 and r.json()["source"] == "trials"


def test_progress_counts_the_model_evaluations(service, monkeypatch, tmp_path):
    """In this process, on the first study's store: the progress reported after every batch
    equals the parameter sets the model (the study's evaluator) was given so far, and
    observing the search leaves its result unchanged."""
    from rpb_opt.search.metrics import Evaluator
    from rpb_opt.search.study import Study

    store = next((service["data"] / "studies" / service["ids"][0]).glob("*.sqlite"))
    counted = [0]
    real = Evaluator.evaluate

    def counting(self, rows, *args, **kwargs):
        counted[0] += len(rows)
        return real(self, rows, *args, **kwargs)

    study = Study.load(store)
    try:
        plain = rigloop.propose_new(study, [], [], 2, 1000)
        monkeypatch.setattr(Evaluator, "evaluate", counting)
        calls: list[tuple[int, int, int]] = []

        def seen(k: int, p: int) -> None:
            calls.append((k, p, counted[0]))

        watched = rigloop.propose_new(study, [], [], 2, 1000, progress=seen)
    finally:
        study.close()
    assert watched == plain
    assert calls[0] == (0, planned(1000), 0)
    assert [k for k, _, _ in calls] == [c for _, _, c in calls]  # reported = made
    assert [k for k, _, _ in calls[1:]] == list(range(80, counted[0] + 1, 80))
    assert counted[0] == plain["evaluations"] == planned(1000) == 960
    # through the files of an ask job: the last progress written is the search's count
    res = rigloop.propose_new_in_store(str(store), [], {}, 2, 1000, channel=str(tmp_path))
    assert rigloop.AskChannel(tmp_path).progress() == {"evaluations": 960, "planned": 960}
    assert res["proposals"] == plain["proposals"]
    # a cancel decided before the search starts: nothing evaluated
    ch = rigloop.AskChannel(tmp_path)
    assert ch.decide("cancel") == "cancel" and ch.decide("store") == "cancel"
    out = rigloop.propose_new_in_store(str(store), [], {}, 2, 1000, channel=str(tmp_path))
    assert out == {"cancelled": True, "evaluations": 0, "planned": None}
