"""The study page end to end in headless Chromium: the same assignment as Python, keyboard and
buttons, progress, resume after a reload, the saved response file scored."""
import json
import time
from pathlib import Path

import pytest

from cuboidmaps.testing_browser import chrome_driver, images_loaded, open_page
from cuboidmaps.userstudy import make, score
from cuboidmaps.userstudy.testing import make_results


def _wait(fn, timeout=15.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = fn()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError("timed out waiting")


def _text(driver, element_id):
    return driver.find_element("id", element_id).text


def test_page_clicks_through_resumes_and_saves_a_scorable_response(tmp_path):
    from selenium.webdriver.common.keys import Keys

    res = make_results(tmp_path / "res", methods=("a", "b", "c"), queries=4)
    study = tmp_path / "study"
    m = make.make_study(res, study, per_rater=8, catch_per_rater=2, seed=0)
    by_id = {q["id"]: q for q in m["questions"]}
    downloads = tmp_path / "downloads"
    downloads.mkdir()
    with chrome_driver() as driver:
        driver.execute_cdp_cmd("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
        # no rater in the URL: the start form asks for one
        open_page(driver, study / "index.html")
        assert driver.find_element("id", "start").is_displayed()
        assert not driver.find_element("id", "question").is_displayed()
        driver.find_element("id", "start-button").click()
        assert "rater id" in _text(driver, "start-error")
        driver.find_element("id", "rater-input").send_keys("carol")
        driver.find_element("id", "start-button").click()
        assert driver.find_element("id", "question").is_displayed()

        # the rater id from the URL; study.js assigns exactly what make.rater_questions does
        driver.get((study / "index.html").resolve().as_uri() + "?rater=alice")
        for rater in ("alice", "bob", "zoë 1", "r-007"):
            js = driver.execute_script("return window.cuboidStudy.raterQuestions(window.STUDY_MANIFEST, arguments[0])",
                                       rater)
            assert js == make.rater_questions(m, rater)
        order = make.rater_questions(m, "alice")
        assert _text(driver, "progress-text") == "Question 1 of 8"

        def shown():
            src = {s: driver.find_element("id", f"img-{s}").get_attribute("src") for s in ("left", "truth", "right")}
            return {s: Path(v).name for s, v in src.items()}

        pressed = []
        keys = [("1", "left"), (Keys.ARROW_DOWN, "similar"), ("3", "right"), (Keys.ARROW_LEFT, "left")]
        body = driver.find_element("tag name", "body")
        for k, (key, choice) in enumerate(keys):
            q = by_id[order[k]]
            assert shown() == {s: Path(q[s]["image"]).name for s in ("left", "truth", "right")}
            _wait(lambda: images_loaded(driver) == [])
            body.send_keys(key)
            pressed.append(choice)
        driver.find_element("id", "answer-right").click()
        pressed.append("right")
        assert _text(driver, "progress-text") == "Question 6 of 8"

        # a reload resumes where the rater was (localStorage)
        driver.refresh()
        _wait(lambda: _text(driver, "progress-text") == "Question 6 of 8")
        assert shown()["left"] == Path(by_id[order[5]]["left"]["image"]).name
        for key, choice in [(Keys.ARROW_RIGHT, "right"), ("2", "similar"), ("1", "left")]:
            driver.find_element("tag name", "body").send_keys(key)
            pressed.append(choice)
        assert driver.find_element("id", "done").is_displayed()
        assert _text(driver, "progress-text") == "8 of 8 answered"
        saved = _wait(lambda: [p for p in downloads.glob("response-*.json")])
    path = saved[0]
    assert path.name == f"response-{m['study_id']}-alice.json"
    data = json.loads(path.read_text())
    assert score.validate_response(data, m) == []
    assert [a["question_id"] for a in data["answers"]] == order
    assert [a["choice"] for a in data["answers"]] == pressed
    assert all(a["seconds"] >= 0 for a in data["answers"]) and data["finished_at"]
    res = score.score_files([path], study, tmp_path / "scored", bootstrap=20, keep_flagged=True)
    assert res["raters_scored"] == 1 and res["rejected"] == []
    assert res["answers_scored"] == sum(by_id[q]["kind"] == "pair" for q in order)
