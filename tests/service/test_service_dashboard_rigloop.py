"""The rig loop from the dashboard in a real headless Chromium: the study page's Ask form and
the Tell form of a pending ask, checked cell by cell against the API, with the refusals a test
engineer can meet (a non-number caught in the page before anything is sent, the server's 422
shown as one line). One screenshot per view under tests/artifacts/service/."""

from __future__ import annotations

import pytest
from selenium.common.exceptions import StaleElementReferenceException
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support import expected_conditions as EC
from selenium.webdriver.support.ui import Select, WebDriverWait
from test_service_api import Api, wait_done
from test_service_dashboard import ART, browser, service, text  # noqa: F401 - fixtures

from rpb_opt.service.testing import tiny_study

ROWS = "#asks-table tbody tr[data-ask]"


def cells(drv, ask: int, metric: str) -> list[str]:
    tr = drv.find_element(By.CSS_SELECTOR, f'{ROWS}[data-ask="{ask}"][data-metric="{metric}"]')
    return [c.text for c in tr.find_elements(By.TAG_NAME, "td")]


def typed(field, value: str) -> None:
    field.clear()
    field.send_keys(value)


def labelled_inputs(drv, css: str) -> list[tuple[str, str]]:
    """(id, label text) of every input and select under ``css``; a missing label is ''."""
    return drv.execute_script("""
        const sel = arguments[0] + ' input, ' + arguments[0] + ' select';
        const label = (i) => document.querySelector('label[for="' + i.id + '"]');
        const text = (i) => (label(i) || {}).textContent || '';
        return [...document.querySelectorAll(sel)].map(i => [i.id, text(i)]);
    """, css)  # fmt: skip


def params_shown(cell: str) -> dict[str, float]:
    return {k: float(v) for k, v in (kv.split("=") for kv in cell.split(", "))}


def open_complete_study(drv, wait, url: str, tok: str, sid: str) -> None:
    """Log in with ``tok`` and open the page of the complete study ``sid`` (no asks yet)."""
    drv.get(url + "/ui")
    wait.until(EC.visibility_of_element_located((By.ID, "login-token")))
    drv.find_element(By.ID, "login-token").send_keys(tok + Keys.ENTER)
    wait.until(EC.visibility_of_element_located((By.ID, "study-list")))
    drv.get(f"{url}/ui#/study/{sid}")
    wait.until(lambda d: text(d, "#study-status") == "complete")
    wait.until(EC.visibility_of_element_located((By.ID, "asks-empty")))


def test_dashboard_ask_and_tell(browser, service):  # noqa: F811 - fixtures
    ART.mkdir(parents=True, exist_ok=True)
    srv, tok = service
    api = Api(srv.url, tok)
    wait = WebDriverWait(browser, 120, poll_frequency=0.2)
    sid = api.post("/v1/studies", json=tiny_study(name="rig_loop", size=32, chunk=4)).json()["id"]
    s = wait_done(api, sid)
    assert s["status"] == "complete"
    open_complete_study(browser, wait, srv.url, tok, sid)
    # every input of the form has a label; the controls are buttons, reachable by keyboard
    assert all(lab.strip() for _, lab in labelled_inputs(browser, "#ask-form"))
    assert browser.find_element(By.ID, "ask-button").get_attribute("tabIndex") == "0"
    browser.execute_script("window.sameDocument = 1;")  # gone if the page reloads
    n_in = browser.find_element(By.ID, "ask-n")
    ex_in = browser.find_element(By.ID, "ask-exploration")
    budget = browser.find_element(By.ID, "ask-budget")

    # n beyond the form's 20: refused in the page, nothing asked
    typed(n_in, "21")
    browser.find_element(By.ID, "ask-button").click()
    wait.until(lambda d: text(d, "#ask-error"))
    assert text(browser, "#ask-error") == "sets (n, 1-20) = 21: a whole number from 1 to 20"
    assert n_in.get_attribute("aria-invalid") == "true"
    assert api.get(f"/v1/studies/{sid}/asks").json()["asks"] == []

    # exploration 11, past the input's bound, goes to the server: its 422 shown as one line
    typed(n_in, "2")
    typed(ex_in, "11")
    typed(budget, "60")
    ex_in.send_keys(Keys.ENTER)  # the form submits from the keyboard
    wait.until(lambda d: "HTTP 422" in text(d, "#ask-error"))
    same = api.post(f"/v1/studies/{sid}/ask", json={"n": 2, "source": "new", "exploration": 11,
                                                    "budget": 60})  # fmt: skip
    assert same.status_code == 422
    assert text(browser, "#ask-error") == "Ask refused: HTTP 422: " + same.json()["error"]
    assert "exploration" in same.json()["error"] and "10" in same.json()["error"]
    assert api.get(f"/v1/studies/{sid}/asks").json()["asks"] == []
    browser.execute_script("document.getElementById('ask-form').scrollIntoView();")
    browser.save_screenshot(str(ART / "rig_ask_refused.png"))

    # two new sets from the form: the rows appear at once (the complete study is not polled)
    Select(browser.find_element(By.ID, "ask-source")).select_by_value("new")
    typed(ex_in, "1.5")
    browser.find_element(By.ID, "ask-button").click()
    wait.until(lambda d: "set(s) asked" in text(d, "#ask-result"))
    assert text(browser, "#ask-error") == ""
    assert browser.execute_script("return window.sameDocument;") == 1
    listed = api.get(f"/v1/studies/{sid}/asks").json()["asks"]
    assert len(listed) == 2 and [a["status"] for a in listed] == ["pending"] * 2
    assert all(a["trial"] is None and a["measurement"] is None for a in listed)
    first, second = listed[0]["ask"], listed[1]["ask"]
    assert text(browser, "#ask-result") == f"2 set(s) asked: ask {first}, {second}"
    per_ask = {a["ask"]: [k for k in s["metrics"] if k in a["predicted"]] for a in listed}
    assert all(len(v) >= 2 for v in per_ask.values())  # at least the two objectives
    rows = browser.find_elements(By.CSS_SELECTOR, ROWS)
    assert len(rows) == sum(len(v) for v in per_ask.values())
    assert [(r.get_attribute("data-ask"), r.get_attribute("data-metric")) for r in rows] == [
        (str(a), k) for a, names in per_ask.items() for k in names]  # fmt: skip
    for a in listed:
        for i, k in enumerate(per_ask[a["ask"]]):
            c = cells(browser, a["ask"], k)
            assert len(c) == 11
            if i == 0:
                assert c[:3] == [str(a["ask"]), "new", "pending"] and c[10] == "Tell"
                shown = params_shown(c[3])
                assert shown.keys() == a["params"].keys()
                for name, v in a["params"].items():
                    assert shown[name] == pytest.approx(v, rel=1e-4)
            else:
                assert c[:4] == ["", "", "", ""] and c[10] == ""
            assert c[4] == k
            assert float(c[5]) == pytest.approx(a["predicted"][k], rel=1e-4)
            corr = a["corrected"].get(k)
            if corr is None:
                assert c[6] == "-"
            else:
                val, std = (float(x) for x in c[6].split(" \u00b1 "))
                assert val == pytest.approx(corr["value"], rel=1e-4)
                assert std == pytest.approx(corr["std"], rel=1e-4)
            assert c[7:10] == ["-", "-", "-"]
    browser.save_screenshot(str(ART / "rig_asked.png"))

    # the Tell form of the first set, opened from the keyboard
    a = listed[0]
    aid, names = a["ask"], per_ask[a["ask"]]
    browser.find_element(By.ID, f"tell-button-{aid}").send_keys(Keys.ENTER)
    form = f"#tell-form-{aid}"
    wait.until(EC.visibility_of_element_located((By.CSS_SELECTOR, form)))
    assert browser.switch_to.active_element.get_attribute("id") == f"tell-{aid}-{names[0]}"
    button = browser.find_element(By.ID, f"tell-button-{aid}")
    assert button.get_attribute("aria-expanded") == "true"
    ids = labelled_inputs(browser, form)
    want = [x for k in names for x in (f"tell-{aid}-{k}", f"tell-{aid}-{k}-u")]
    assert [i for i, _ in ids] == [*want, f"tell-{aid}-notes", f"tell-{aid}-package"]
    assert all(lab.strip() for _, lab in ids)
    value = browser.find_element(By.ID, f"tell-{aid}-{names[0]}")
    unc = browser.find_element(By.ID, f"tell-{aid}-{names[0]}-u")
    value2 = browser.find_element(By.ID, f"tell-{aid}-{names[1]}")
    err = f"#tell-error-{aid}"

    # a redraw of the table (here a set asked through the API, then a refresh as a poll
    # makes it) keeps the open form and what was typed in it
    value.send_keys("1,5e-6")
    by_trial = api.post(f"/v1/studies/{sid}/ask", json={"n": 1, "source": "trials"}).json()
    t_ask = by_trial["proposals"][0]
    browser.execute_script("return studyView(arguments[0]);", sid)
    listed = api.get(f"/v1/studies/{sid}/asks").json()["asks"]
    assert len(listed) == 3 and listed[2]["trial"] == t_ask["trial"]
    t_aid = listed[2]["ask"]
    assert cells(browser, t_aid, s["metrics"][0])[1:3] == [f"trial {t_ask['trial']}", "pending"]
    assert browser.find_element(By.ID, f"tell-{aid}-{names[0]}").get_attribute("value") == "1,5e-6"
    assert browser.switch_to.active_element.get_attribute("id") == f"tell-{aid}-{names[0]}"

    # a non-number (the decimal comma): refused in the page naming the field, nothing sent
    before = api.get(f"/v1/studies/{sid}/measurements").json()["measurements"]
    value.send_keys(Keys.ENTER)
    wait.until(lambda d: text(d, err))
    assert text(browser, err) == (f'{names[0]} measured = "1,5e-6": not a number '
                                  "(e.g. 0.5 or 2.1e-6)")  # fmt: skip
    assert value.get_attribute("aria-invalid") == "true"
    typed(value, "2e-6")
    typed(unc, "1e-7x")
    browser.find_element(By.ID, f"tell-send-{aid}").click()
    wait.until(lambda d: "uncertainty" in text(d, err))
    assert text(browser, err) == (f'{names[0]} uncertainty (std, optional) = "1e-7x": not a '
                                  "number (e.g. 0.5 or 2.1e-6)")  # fmt: skip
    assert api.get(f"/v1/studies/{sid}/asks").json()["asks"] == listed
    assert api.get(f"/v1/studies/{sid}/measurements").json()["measurements"] == before == []
    browser.save_screenshot(str(ART / "rig_tell_form.png"))

    # a value the server refuses (negative uncertainty): its 422 shown, nothing stored
    typed(unc, "-1e-7")
    browser.find_element(By.ID, f"tell-send-{aid}").click()
    wait.until(lambda d: "HTTP 422" in text(d, err))
    same = api.post(a["tell"], json={"metrics": {names[0]: 2e-6}, "uncertainty": {names[0]: -1e-7}})
    assert same.status_code == 422
    assert text(browser, err) == "Tell refused: HTTP 422: " + same.json()["error"]
    assert same.json()["error"].startswith(f"uncertainty.{names[0]} = -1e-07")
    assert api.get(f"/v1/studies/{sid}/asks").json()["asks"] == listed

    # the measurement: measured, error and error / uncertainty as typed, against the API
    p0, p1 = a["predicted"][names[0]], a["predicted"][names[1]]
    v0, u0, v1 = repr(1.3 * p0), repr(0.04 * p0), repr(0.9 * p1)
    typed(value, v0)
    typed(unc, u0)
    typed(value2, v1)
    typed(browser.find_element(By.ID, f"tell-{aid}-notes"), "rig run B")
    browser.find_element(By.ID, f"tell-send-{aid}").click()
    wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, f'{ROWS}.ask-told[data-ask="{aid}"]'))
    assert not browser.find_elements(By.CSS_SELECTOR, form)
    assert text(browser, "#rig-message") == f"ask {aid} told: {names[0]}, {names[1]}"
    assert browser.execute_script("return window.sameDocument;") == 1
    told = api.get(f"/v1/studies/{sid}/asks").json()["asks"][0]
    assert told["ask"] == aid and told["status"] == "told"
    m = told["measurement"]
    assert m["notes"] == "rig run B" and set(m["metrics"]) == {names[0], names[1]}
    err0 = float(v0) - p0  # from what was typed and the stored prediction
    assert m["metrics"][names[0]]["measured"] == float(v0)
    assert m["metrics"][names[0]]["uncertainty"] == float(u0)
    assert m["metrics"][names[0]]["error"] == pytest.approx(err0, rel=1e-12)
    assert m["metrics"][names[0]]["z"] == pytest.approx(err0 / float(u0), rel=1e-12)
    assert err0 / float(u0) == pytest.approx(7.5, rel=1e-9)  # (1.3 - 1) / 0.04
    assert m["metrics"][names[1]]["z"] is None
    c = cells(browser, aid, names[0])
    assert c[2] == "told" and c[10] == "Tell again"
    assert float(c[7]) == pytest.approx(float(v0), rel=1e-4)
    assert float(c[8]) == pytest.approx(err0, rel=1e-4)
    assert float(c[8]) == pytest.approx(m["metrics"][names[0]]["error"], rel=1e-4)
    assert float(c[9]) == pytest.approx(7.5, rel=1e-4)
    c = cells(browser, aid, names[1])
    assert float(c[7]) == pytest.approx(float(v1), rel=1e-4)
    assert float(c[8]) == pytest.approx(float(v1) - p1, rel=1e-4)
    assert float(c[8]) == pytest.approx(m["metrics"][names[1]]["error"], rel=1e-4)
    assert c[9] == "-"  # no uncertainty told
    # the other sets stay pending with their Tell buttons; the measurement table has the tell
    for other in (listed[1]["ask"], t_aid):
        assert browser.find_element(By.ID, f"tell-button-{other}").text == "Tell"
    meas = [[td.text for td in r.find_elements(By.TAG_NAME, "td")]
            for r in browser.find_elements(By.CSS_SELECTOR, "#measure-table tbody tr")]  # fmt: skip
    by_metric = {r[1]: r for r in meas}
    assert len(meas) == 2 and set(by_metric) == {names[0], names[1]}
    assert all(r[0] == f"ask {aid}" and r[7] == "rig run B" for r in meas)
    assert float(by_metric[names[0]][6]) == pytest.approx(7.5, rel=1e-4)
    # a set re-ranked from the study's trials is told as that trial (its own tell path)
    k0 = s["metrics"][0]
    browser.find_element(By.ID, f"tell-button-{t_aid}").click()
    wait.until(EC.visibility_of_element_located((By.ID, f"tell-{t_aid}-{k0}")))
    v_t = repr(1.1 * t_ask["predicted"][k0])
    browser.find_element(By.ID, f"tell-{t_aid}-{k0}").send_keys(v_t + Keys.ENTER)
    wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, f'{ROWS}.ask-told[data-ask="{t_aid}"]'))
    m_t = api.get(f"/v1/studies/{sid}/measurements").json()["measurements"]
    trial_told = [x for x in m_t if x["trial"] == t_ask["trial"]]
    assert len(trial_told) == 1 and trial_told[0]["metrics"][k0]["measured"] == float(v_t)
    c = cells(browser, t_aid, k0)
    assert c[2] == "told" and float(c[7]) == pytest.approx(float(v_t), rel=1e-4)
    assert float(c[8]) == pytest.approx(float(v_t) - t_ask["predicted"][k0], rel=1e-4)
    # a repeat run of the first set, told again from its row: the latest measurement is
    # shown (a metric it leaves out shows none); the measurement table keeps both tells
    shown = cells(browser, aid, names[0])[7]
    browser.find_element(By.ID, f"tell-button-{aid}").click()
    wait.until(EC.visibility_of_element_located((By.ID, f"tell-form-{aid}")))
    legend = browser.find_element(By.CSS_SELECTOR, f"#tell-form-{aid} legend").text
    assert legend == f"Another rig measurement of ask {aid} (new set)"
    field = browser.find_element(By.ID, f"tell-{aid}-{names[0]}")
    assert field.get_attribute("placeholder").endswith(f"last {shown}")
    v2, u2 = repr(1.2 * p0), repr(0.05 * p0)
    field.send_keys(v2)
    browser.find_element(By.ID, f"tell-{aid}-{names[0]}-u").send_keys(u2 + Keys.ENTER)
    wait.until(lambda d: text(d, "#rig-message") == f"ask {aid} told: {names[0]}")
    wait.until(lambda d: not d.find_elements(By.ID, f"tell-form-{aid}"))
    redrawn = WebDriverWait(browser, 60, 0.2, ignored_exceptions=(StaleElementReferenceException,))
    redrawn.until(lambda d: cells(d, aid, names[1])[7] == "-")  # the latest measurement shown
    again = api.get(f"/v1/studies/{sid}/asks").json()["asks"][0]
    assert again["status"] == "told" and set(again["measurement"]["metrics"]) == {names[0]}
    m2 = again["measurement"]["metrics"][names[0]]
    assert m2["measured"] == float(v2) and m2["z"] == pytest.approx(4.0, rel=1e-9)  # 0.2 / 0.05
    c = cells(browser, aid, names[0])
    assert c[2] == "told" and float(c[7]) == pytest.approx(float(v2), rel=1e-4)
    assert float(c[8]) == pytest.approx(float(v2) - p0, rel=1e-4)
    assert float(c[9]) == pytest.approx(4.0, rel=1e-4)
    assert cells(browser, aid, names[1])[7:10] == ["-", "-", "-"]
    meas = [[td.text for td in r.find_elements(By.TAG_NAME, "td")]
            for r in browser.find_elements(By.CSS_SELECTOR, "#measure-table tbody tr")]  # fmt: skip
    assert sum(r[0] == f"ask {aid}" for r in meas) == 3
    assert len(api.get(f"/v1/studies/{sid}/measurements").json()["measurements"]) == 3
    # the keyboard: Enter opens the last pending set's form, Escape closes it, focus returns
    last = browser.find_element(By.ID, f"tell-button-{listed[1]['ask']}")
    assert last.text == "Tell"
    last.send_keys(Keys.ENTER)
    wait.until(EC.visibility_of_element_located((By.ID, f"tell-form-{listed[1]['ask']}")))
    browser.switch_to.active_element.send_keys(Keys.ESCAPE)
    wait.until(lambda d: not d.find_elements(By.ID, f"tell-form-{listed[1]['ask']}"))
    assert browser.switch_to.active_element.get_attribute("id") == last.get_attribute("id")
    assert last.get_attribute("aria-expanded") == "false"
    # that set told meanwhile elsewhere (here through the API) while its form is open: the
    # redraw closes the form and says why, and its button becomes Tell again
    pending = listed[1]
    last.send_keys(Keys.ENTER)
    wait.until(EC.visibility_of_element_located((By.ID, f"tell-form-{pending['ask']}")))
    k1 = per_ask[pending["ask"]][0]
    api.post(pending["tell"], json={"metrics": {k1: pending["predicted"][k1]}}).raise_for_status()
    browser.execute_script("return studyView(arguments[0]);", sid)
    wait.until(lambda d: not d.find_elements(By.ID, f"tell-form-{pending['ask']}"))
    closed = "its form is closed (Tell again adds a repeat run)"
    assert text(browser, "#rig-message") == f"ask {pending['ask']} was told meanwhile: {closed}"
    assert browser.find_element(By.ID, f"tell-button-{pending['ask']}").text == "Tell again"
    assert cells(browser, pending["ask"], k1)[2] == "told"
    browser.execute_script("document.getElementById('asks-heading').scrollIntoView();")
    browser.save_screenshot(str(ART / "rig_told.png"))
