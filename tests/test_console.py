"""`sarl console`: a real server process on 127.0.0.1, used as an operator would, over HTTP and in a real browser.

One server for the module (SkillVLA on PlaceCube: the scripted skills make each decision a second or
two). The HTTP test is the scripted operator the paper's protocol needs (record, a failed attempt
retried, label, save, train from the file); the browser test drives Debian's chromium headless through
its chromedriver (``scripts/setup_browser.sh``; nothing is downloaded), clicking what a person clicks.
"""

import json
import shutil
import urllib.error
import urllib.request

import pytest

from sarl_torchrl.cli import main
from sarl_torchrl.console.client import call
from tests.servers import free_port, sarl_server

TASK = "SARL-PlaceCubeOnPlate-v2"


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    out = tmp_path_factory.mktemp("console")
    port = free_port()
    with sarl_server("console", port, out, b"ok", f"task={TASK}", "vla=skill", "threads=1") as proc:
        yield f"http://127.0.0.1:{port}", out, proc


def _call(base, path, data=None):
    return call(base, path, data)


def test_a_scripted_operator_records_demonstrations_and_training_reads_them(console, tmp_path):
    base, out, _ = console
    code, s = _call(base, "/api/state")
    assert code == 200 and s["task"] == TASK and s["status"] == "ready" and s["instruction"]
    assert _call(base, "/api/label", {"success": True}) == (409, {"error": "nothing to label: send a prompt first"})
    assert _call(base, "/api/prompt", {"text": "   "})[0] == 409
    assert _call(base, "/api/prompt", {"prompt": "x"})[0] == 400  # malformed: no "text"
    assert _call(base, "/api/label", {"success": "yes"})[0] == 400
    assert _call(base, "/api/record", {"on": True})[1]["recording"]
    # an attempt that fails (the operator sends the wrong prompt and says so): a retry
    code, s = _call(base, "/api/prompt", {"text": "move left"})
    assert code == 200 and [d["prompt"] for d in s["decisions"]] == ["move left"]
    code, s = _call(base, "/api/label", {"success": False})
    assert s["retries"] == 1 and s["recorded"] == 1 and s["episode"] == 1 and s["decisions"] == []
    for prompt in ("pick up the red cube", "place it on the green plate"):
        code, s = _call(base, "/api/prompt", {"text": prompt})
        assert code == 200, s
    assert s["status"] == "waiting for a label" and s["decisions"][-1]["success"]  # SkillVLA places the cube
    assert _call(base, "/api/prompt", {"text": "pick up the red cube"})[0] == 409  # the episode has ended
    code, s = _call(base, "/api/label", {"success": True})
    assert (s["recorded"], s["recorded_successes"], s["retries"]) == (2, 1, 1)
    assert _call(base, "/api/pause", {})[1]["status"] == "paused"
    assert _call(base, "/api/prompt", {"text": "pick up the red cube"}) == (409, {"error": "paused: resume first"})
    assert _call(base, "/api/resume", {})[1]["status"] == "ready"
    assert _call(base, "/api/save", {"path": str(tmp_path / "elsewhere")})[0] == 409  # only inside the console's out
    demos = out / "demos_http"
    code, s = _call(base, "/api/save", {"path": "demos_http"})
    assert code == 200 and s["saved_to"] == str(demos)
    req = urllib.request.Request(base + "/api/reset", data=b"{}", headers={"Content-Type": "text/plain"}, method="POST")
    with pytest.raises(urllib.error.HTTPError) as err:  # a cross-site "simple" POST is not JSON: refused
        urllib.request.urlopen(req, timeout=30)
    assert err.value.code == 400
    doc = json.loads((demos / "demos.json").read_text())
    assert [e["success"] for e in doc["episodes"]] == [False, True] and doc["retries"] == 1
    assert doc["episodes"][1]["prompts"] == ["pick up the red cube", "place it on the green plate"]
    assert doc["episode_of"] == [0, 1, 1] and doc["recorded_by"] == "sarl console" and doc["task"] == TASK
    with urllib.request.urlopen(base + "/api/frame.png", timeout=60) as r:
        assert r.headers["Content-Type"] == "image/png" and r.read()[:8] == b"\x89PNG\r\n\x1a\n"
    # the file trains SARL: its successful episode seeds the cache and the buffer
    args = ["train", f"task={TASK}", "vla=skill", "train.num_episodes=0", "train.human_demos=1", f"train.demos={demos}"]
    args += [
        "train.learning_starts=0",
        "eval.eval_every=1",
        "eval.num_evaluations=1",
        "video.enabled=false",
        "logger.wandb=false",
    ]
    assert main([*args, f"out={tmp_path / 'run'}"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["demo_successes"] == [True] and summary["transitions"] == 2
    assert {"pick up the red cube", "place it on the green plate"} <= set(summary["prompt_cache"])


@pytest.mark.skipif(shutil.which("chromedriver") is None, reason="chromium-driver is not installed (make setup installs it)")
def test_a_person_steers_and_records_in_a_real_browser(console, tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    base, out, _ = console
    _call(base, "/api/reset", {})  # whatever the HTTP test left: a fresh layout, not recording
    _call(base, "/api/record", {"on": False})
    opts = webdriver.ChromeOptions()
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1100,800"):
        opts.add_argument(a)
    opts.binary_location = shutil.which("chromium")
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
    try:
        wait = WebDriverWait(driver, 120)
        driver.get(base + "/")
        wait.until(lambda d: d.find_element(By.ID, "instruction").text == "put the red cube on the green plate")
        wait.until(
            lambda d: d.execute_script("const i = document.getElementById('frame'); return i.complete && i.naturalWidth > 0")
        )
        before = int(driver.find_element(By.ID, "recorded").text)
        driver.find_element(By.ID, "record").click()
        wait.until(ec.text_to_be_present_in_element((By.ID, "record"), "Stop recording"))
        for i, prompt in enumerate(("pick up the red cube", "place it on the green plate"), start=1):
            box = driver.find_element(By.ID, "prompt")
            box.clear()
            box.send_keys(prompt)
            driver.find_element(By.ID, "send").click()
            wait.until(lambda d, i=i: len(d.find_elements(By.CSS_SELECTOR, "#decisions tr")) == i)
        last = "return document.querySelector('#decisions tr:last-child td:nth-child(2)').textContent"  # the table re-renders
        assert driver.execute_script(last) == "place it on the green plate"
        driver.find_element(By.ID, "pause").click()
        wait.until(ec.text_to_be_present_in_element((By.ID, "status"), "paused"))
        driver.find_element(By.ID, "prompt").send_keys("\ue007")  # Enter while paused: the page says why not
        wait.until(ec.text_to_be_present_in_element((By.ID, "error"), "paused: resume first"))
        driver.find_element(By.ID, "resume").click()
        wait.until(lambda d: d.find_element(By.ID, "status").text != "paused")
        driver.find_element(By.ID, "success").click()  # the operator's verdict (the env may not have ended it)
        wait.until(lambda d: int(d.find_element(By.ID, "recorded").text) == before + 1)
        driver.find_element(By.ID, "save").click()
        wait.until(lambda d: d.find_element(By.ID, "saved_to").text == str(out / "demos"))
        shot = tmp_path / "console.png"
        driver.save_screenshot(str(shot))
        assert shot.stat().st_size > 10_000
    finally:
        driver.quit()
    doc = json.loads((out / "demos" / "demos.json").read_text())
    assert doc["episodes"][-1]["prompts"] == ["pick up the red cube", "place it on the green plate"]
    assert doc["episodes"][-1]["success"] is True
