"""The dashboard in a real headless Chromium (selenium + chromedriver): log in with a token,
watch a small study finish, check what each view shows against the API; one screenshot per
view under tests/artifacts/service/."""

from __future__ import annotations

import shutil
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support import expected_conditions as EC
from selenium.webdriver.support.ui import WebDriverWait
from test_service_api import Api, new_token, wait_done

from rpb_opt.service.testing import ServerProcess, tiny_study

ART = Path(__file__).resolve().parents[1] / "artifacts" / "service"


def _binary(*names: str) -> str:
    for n in names:
        p = shutil.which(n) or (n if Path(n).exists() else None)
        if p:
            return p
    raise RuntimeError(f"none of {names} found: apt-get install chromium chromium-driver")


@pytest.fixture(scope="module")
def browser():
    profile = tempfile.mkdtemp(prefix="rpb-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = _binary("chromium", "chromium-browser", "/usr/lib/chromium/chromium")
    for a in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", "--no-first-run",
              "--disable-dev-shm-usage", f"--user-data-dir={profile}",
              "--window-size=1400,2400"):  # fmt: skip
        opts.add_argument(a)
    service = Service(_binary("chromedriver", "/usr/lib/chromium/chromedriver"))
    drv = webdriver.Chrome(service=service, options=opts)  # fails, never skips
    try:
        yield drv
    finally:
        drv.quit()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    data = tmp_path_factory.mktemp("dash") / "data"
    tok = new_token(data, "alice")
    srv = ServerProcess(data, workers=1).start()
    try:
        yield srv, tok
    finally:
        srv.stop()


def text(drv, css: str) -> str:
    return drv.find_element(By.CSS_SELECTOR, css).text


def test_dashboard_views(browser, service):
    ART.mkdir(parents=True, exist_ok=True)
    srv, tok = service
    api = Api(srv.url, tok)
    wait = WebDriverWait(browser, 90, poll_frequency=0.2)
    # log in
    browser.get(srv.url + "/ui")
    wait.until(EC.visibility_of_element_located((By.ID, "login-token")))
    browser.save_screenshot(str(ART / "login.png"))
    browser.find_element(By.ID, "login-token").send_keys("rpbo_1_wrongwrongwrongwrongwrong")
    browser.find_element(By.ID, "login-button").click()
    wait.until(lambda d: "revoked API token" in text(d, "#login-error"))
    field = browser.find_element(By.ID, "login-token")
    field.clear()
    field.send_keys(tok)
    browser.find_element(By.ID, "login-button").click()
    wait.until(EC.visibility_of_element_located((By.ID, "study-list")))
    assert text(browser, "#who") == "alice"
    # submit while the list is open: it appears and runs
    sid = api.post("/v1/studies", json=tiny_study(name="dash_sweep", size=64, chunk=2,
                                                  sensitivity=True)).json()["id"]  # fmt: skip
    row = f'#study-list tr[data-id="{sid}"]'
    wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, row))
    assert "dash_sweep" in text(browser, row)
    browser.save_screenshot(str(ART / "study_list.png"))
    # the study page: live progress until complete
    browser.find_element(By.CSS_SELECTOR, f"{row} a").click()
    wait.until(EC.visibility_of_element_located((By.ID, "study-status")))
    seen = set()

    def finished(d):
        status = text(d, "#study-status")  # read once: the page updates between reads
        seen.add(status)
        return status == "complete"

    wait.until(finished)
    s = wait_done(api, sid)
    assert "complete" in seen
    wait.until(lambda d: "64 / 64 trials" in text(d, "#progress-sweep"))
    assert text(browser, "#progress-sensitivity").strip().endswith("trials")
    # best trials as the API gives them
    best = s["best"]["sync_error_rms"]["overall"]
    cells = browser.find_elements(By.CSS_SELECTOR, "#best-table tbody tr")
    assert len(cells) == 2
    first = [c.text for c in cells[0].find_elements(By.TAG_NAME, "td")]
    assert first[0] == "sync_error_rms" and first[3] == str(best["number"])
    assert float(first[2]) == pytest.approx(best["metrics"]["sync_error_rms"], rel=1e-4)
    # Pareto front rows = the API's front
    par = api.get(f"/v1/studies/{sid}/pareto").json()
    wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#pareto-table tbody tr"))
               == len(par["numbers"]))  # fmt: skip
    shown = [r.find_element(By.TAG_NAME, "td").text
             for r in browser.find_elements(By.CSS_SELECTOR, "#pareto-table tbody tr")]  # fmt: skip
    assert shown == [str(n) for n in par["numbers"]]
    # plots drawn (PNG decoded by the browser), Sobol table filled
    for name in ("pareto", "map_sync_error_rms", "sobol"):
        js = f"const i = document.getElementById('plot-{name}'); return i && i.naturalWidth > 0;"
        wait.until(lambda d, js=js: d.execute_script(js))
    sob = browser.find_elements(By.CSS_SELECTOR, "#sobol-table tbody tr")
    assert len(sob) == 4  # 2 objectives x 2 parameters
    browser.save_screenshot(str(ART / "study.png"))
    # rig in the loop: a told trial appears with its prediction
    n = best["number"]
    pred = best["metrics"]["sync_error_rms"]
    api.post(f"/v1/studies/{sid}/trials/{n}/tell", json={
        "metrics": {"sync_error_rms": 1.5 * pred}, "uncertainty": {"sync_error_rms": 0.1 * pred},
        "notes": "rig run A"}).raise_for_status()  # fmt: skip
    browser.refresh()
    wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#measure-table tbody tr"))
    tds = [c.text for c in browser.find_elements(By.CSS_SELECTOR, "#measure-table tbody td")]
    assert tds[0] == str(n) and tds[1] == "sync_error_rms" and tds[7] == "rig run A"
    assert float(tds[2]) == pytest.approx(pred, rel=1e-4)
    assert float(tds[3]) == pytest.approx(1.5 * pred, rel=1e-4)
    assert float(tds[6]) == pytest.approx(5.0, rel=1e-4)  # (1.5 - 1) / 0.1
    told = api.get(f"/v1/studies/{sid}/measurements").json()["measurements"][0]
    at = datetime.fromtimestamp(told["created_at"], timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
    assert told["told_by"] == "alice" and tds[8] == f"alice, {at} UTC"
    wait.until(lambda d: d.execute_script(
        "const i = document.getElementById('plot-prediction_vs_measurement');"
        "return i && i.naturalWidth > 0;"))  # fmt: skip
    browser.save_screenshot(str(ART / "prediction_vs_measurement.png"))
    # rig in the loop: the asked sets, pending with the prediction, then told
    by_trial = api.post(f"/v1/studies/{sid}/ask", json={"n": 2, "source": "trials"}).json()
    new = api.post(f"/v1/studies/{sid}/ask", json={"n": 1, "budget": 20}).json()
    assert len(by_trial["proposals"]) == 2 and len(new["proposals"]) == 1
    t_ask = by_trial["proposals"][0]
    n_ask = new["proposals"][0]
    listed = api.get(f"/v1/studies/{sid}/asks").json()["asks"]
    assert [a["status"] for a in listed] == ["pending"] * 3
    assert [a["ask"] for a in listed[2:]] == [p["ask"] for p in new["proposals"]]
    assert [a["trial"] for a in listed[:2]] == [p["trial"] for p in by_trial["proposals"]]
    n_rows = sum(len([k for k in s["metrics"] if k in a["predicted"]]) for a in listed)
    assert n_rows >= 3 * 2  # at least the two objectives per asked set
    browser.refresh()
    rows = "#asks-table tbody tr"
    wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, rows)) == n_rows)

    def ask_cells(ask: int, metric: str) -> list[str]:
        tr = browser.find_element(By.CSS_SELECTOR,
                                  f'{rows}[data-ask="{ask}"][data-metric="{metric}"]')  # fmt: skip
        return [c.text for c in tr.find_elements(By.TAG_NAME, "td")]

    aid_t = listed[0]["ask"]
    c = ask_cells(aid_t, "sync_error_rms")
    assert c[1] == f"trial {t_ask['trial']}" and c[2] == "pending"
    assert float(c[5]) == pytest.approx(t_ask["predicted"]["sync_error_rms"], rel=1e-4)
    assert c[7] == "-"  # nothing measured yet
    c = ask_cells(n_ask["ask"], "sync_error_rms")
    assert c[1] == "new" and c[2] == "pending"
    for name, v in n_ask["params"].items():
        assert f"{name}=" in c[3]
        shown = float(c[3].split(f"{name}=")[1].split(",")[0])
        assert shown == pytest.approx(v, rel=1e-4)
    assert float(c[5]) == pytest.approx(n_ask["predicted"]["sync_error_rms"], rel=1e-4)
    corr = n_ask["corrected"]["sync_error_rms"]
    val, std = (float(x) for x in c[6].split(" \u00b1 "))
    assert val == pytest.approx(corr["value"], rel=1e-4)
    assert std == pytest.approx(corr["std"], rel=1e-4)
    # tell the new set: measured beside the prediction, error and error / uncertainty
    p_new = n_ask["predicted"]["sync_error_rms"]
    api.post(n_ask["tell"], json={"metrics": {"sync_error_rms": 1.2 * p_new},
                                  "uncertainty": {"sync_error_rms": 0.05 * p_new}}
             ).raise_for_status()  # fmt: skip
    browser.refresh()
    sel = f'{rows}.ask-told[data-ask="{n_ask["ask"]}"]'
    wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, sel))
    c = ask_cells(n_ask["ask"], "sync_error_rms")
    assert c[2] == "told"
    assert float(c[7]) == pytest.approx(1.2 * p_new, rel=1e-4)
    assert float(c[8]) == pytest.approx(0.2 * p_new, rel=1e-3)
    assert float(c[9]) == pytest.approx(4.0, rel=1e-3)  # 0.2 / 0.05
    assert ask_cells(aid_t, "sync_error_rms")[2] == "pending"
    browser.execute_script("document.getElementById('asks-table').scrollIntoView();")
    browser.save_screenshot(str(ART / "asks.png"))
    # export download of a trial whose loop certificate passes
    from test_service_api import exportable

    n_ok = exportable(api, sid)["trial"]
    browser.find_element(By.ID, "export-trial").send_keys(str(n_ok))
    browser.find_element(By.ID, "export-button").click()
    wait.until(lambda d: d.find_elements(By.ID, "export-link"))
    assert f"trial {n_ok}," in text(browser, "#export-result")
    href = browser.find_element(By.ID, "export-link").get_attribute("href")
    assert href.startswith("blob:")
    browser.save_screenshot(str(ART / "export.png"))
