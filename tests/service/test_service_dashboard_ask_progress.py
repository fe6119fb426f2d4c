"""The dashboard's ask for new parameter sets as a job, in a real headless Chromium: the
progress bar with the search's model evaluations (checked against the API's job status),
the rows once it is done, and the Cancel button stopping a search mid-way with nothing
stored. Screenshots under tests/artifacts/service/."""

from __future__ import annotations

import re

from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support.ui import Select, WebDriverWait
from test_service_api import Api, wait_done
from test_service_ask_jobs import POPSIZE, planned, slow_study
from test_service_dashboard import ART, browser, service, text  # noqa: F401 - fixtures
from test_service_dashboard_rigloop import open_complete_study, typed

GEN = 2 * POPSIZE  # model evaluations per generation (two free parameters)


def bar(drv) -> tuple[int, int, str, bool]:
    """The progress bar's value and max, its text and whether it is shown, read at once."""
    v, m, t, hidden = drv.execute_script("""
        const b = document.getElementById('ask-progress');
        return [b.value, b.max, document.getElementById('ask-progress-text').textContent,
                document.getElementById('ask-job').hidden];
    """)  # fmt: skip
    return int(v), int(m), t, not hidden


def rows(drv) -> list[tuple[str, str]]:
    trs = drv.find_elements(By.CSS_SELECTOR, "#asks-table tbody tr[data-ask]")
    return [(r.get_attribute("data-ask"), r.get_attribute("data-metric")) for r in trs]


def test_dashboard_ask_progress_and_cancel(browser, service):  # noqa: F811 - fixtures
    ART.mkdir(parents=True, exist_ok=True)
    srv, tok = service
    api = Api(srv.url, tok)
    wait = WebDriverWait(browser, 300, poll_frequency=0.05)
    sid = api.post("/v1/studies", json=slow_study("ask_progress")).json()["id"]
    assert wait_done(api, sid, 300)["status"] == "complete"
    open_complete_study(browser, wait, srv.url, tok, sid)
    assert not bar(browser)[3]  # no job, no bar
    # the bar is labelled; a <progress> gives assistive technology its value and max
    label = "return document.getElementById('ask-progress').labels[0].textContent;"
    assert browser.execute_script(label) == "search progress"
    typed(browser.find_element(By.ID, "ask-n"), "2")
    typed(browser.find_element(By.ID, "ask-budget"), "5000")

    # a whole ask: the bar follows the job's evaluations, then the rows appear
    browser.find_element(By.ID, "ask-button").click()
    wait.until(lambda d: bar(d)[3] and bar(d)[0] > 0)
    v1, m1, t1, _ = bar(browser)
    assert m1 == 5000 and t1 == f"{v1} / 5000 model evaluations" and v1 % GEN == 0
    assert browser.find_element(By.ID, "ask-button").get_attribute("disabled") == "true"
    job = browser.find_element(By.ID, "ask-job").get_attribute("data-job")
    url = f"/v1/studies/{sid}/ask-jobs/{job}"
    st = api.get(url).json()
    assert st["budget"] == 5000 and st["evaluations"] >= v1  # the page is at most a poll behind
    wait.until(lambda d: bar(d)[0] > v1 or not bar(d)[3])
    v2, _, t2, shown = bar(browser)
    assert shown and v2 > v1, (v1, v2)  # it moved while the search ran: polled, not final
    assert t2 == f"{v2} / 5000 model evaluations"
    browser.execute_script("document.getElementById('ask-form').scrollIntoView();")
    browser.save_screenshot(str(ART / "rig_ask_progress.png"))
    wait.until(lambda d: "set(s) asked" in text(d, "#ask-result"))
    st = api.get(url).json()
    assert st["status"] == "done" and st["evaluations"] == planned(5000) == 4800
    listed = api.get(f"/v1/studies/{sid}/asks").json()["asks"]
    ids = [p["ask"] for p in st["result"]["proposals"]]
    assert [a["ask"] for a in listed] == ids and len(ids) == 2
    assert text(browser, "#ask-result") == f"2 set(s) asked: ask {ids[0]}, {ids[1]}"
    assert text(browser, "#ask-error") == ""
    assert not bar(browser)[3]
    assert browser.find_element(By.ID, "ask-button").get_attribute("disabled") is None
    for a in ids:
        assert browser.find_elements(By.CSS_SELECTOR, f'#asks-table tr[data-ask="{a}"]')

    # the Cancel button: the search stops mid-way, nothing is stored
    drawn = rows(browser)
    browser.find_element(By.ID, "ask-button").click()
    wait.until(lambda d: bar(d)[3] and bar(d)[0] > 0 and
               d.find_element(By.ID, "ask-job").get_attribute("data-job") != job)  # fmt: skip
    seen = bar(browser)[0]
    job2 = browser.find_element(By.ID, "ask-job").get_attribute("data-job")
    cancel = browser.find_element(By.ID, "ask-cancel")
    assert cancel.tag_name == "button" and cancel.text == "Cancel"
    cancel.send_keys(Keys.ENTER)  # from the keyboard
    wait.until(lambda d: text(d, "#ask-result").startswith("Ask cancelled"))
    line = text(browser, "#ask-result")
    m = re.fullmatch(r"Ask cancelled after (\d+) of 5000 model evaluations: nothing stored", line)
    assert m, line
    k = int(m.group(1))
    st = api.get(f"/v1/studies/{sid}/ask-jobs/{job2}").json()
    assert st["status"] == "cancelled" and st["evaluations"] == k
    assert seen <= k < 4800 and k % GEN == 0  # mid-way, after whole generations
    assert api.get(f"/v1/studies/{sid}/asks").json()["asks"] == listed  # nothing stored
    assert not bar(browser)[3] and text(browser, "#ask-error") == ""
    assert browser.find_element(By.ID, "ask-button").get_attribute("disabled") is None
    # the focus, on the Cancel button now hidden, is back on the Ask button
    assert browser.switch_to.active_element.get_attribute("id") == "ask-button"
    assert rows(browser) == drawn  # the table as it was
    browser.save_screenshot(str(ART / "rig_ask_cancelled.png"))

    # source "trials" is instant: answered synchronously, no job and no bar
    browser.execute_script("""
        window.jobShown = false;
        new MutationObserver(() => { if (!document.getElementById('ask-job').hidden)
            window.jobShown = true; }).observe(document.getElementById('ask-job'),
            {attributes: true});
    """)  # fmt: skip
    Select(browser.find_element(By.ID, "ask-source")).select_by_value("trials")
    typed(browser.find_element(By.ID, "ask-n"), "1")
    browser.find_element(By.ID, "ask-button").click()
    wait.until(lambda d: text(d, "#ask-result") == "1 set(s) asked")
    assert browser.execute_script("return window.jobShown;") is False
    assert len(api.get(f"/v1/studies/{sid}/asks").json()["asks"]) == 3
