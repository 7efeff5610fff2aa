"""The console page's screenshots in docs/console/: a real `sarl console`, driven in headless chromium.

    .venv/bin/python scripts/console_screenshots.py [--task SARL-PlaceCubeOnPlate-v2] [--out docs/console] [extra overrides...]

Starts the console (FlowVLA, the default VLA), sends the task's first prompt-oracle prompts through the
page, and saves the page before, after the first prompt and after the episode is labelled.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="SARL-PlaceCubeOnPlate-v2")
    ap.add_argument("--prompts", nargs="+", default=["pick up the red cube", "place it on the green plate"])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "console")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_args()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from sarl_torchrl.utils.local_server import free_port, sarl_server

    port, work = free_port(), Path(tempfile.mkdtemp())
    a.out.mkdir(parents=True, exist_ok=True)
    with sarl_server("console", port, work, None, f"task={a.task}", *a.overrides, cwd=ROOT, stdout=None, up_s=300):
        opts = webdriver.ChromeOptions()
        for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1100,720"):
            opts.add_argument(arg)
        opts.binary_location = shutil.which("chromium")
        d = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
        try:
            wait = WebDriverWait(d, 300)
            d.get(f"http://127.0.0.1:{port}/")
            wait.until(
                lambda d: d.execute_script("const i = document.getElementById('frame'); return i.complete && i.naturalWidth > 0")
            )
            d.find_element(By.ID, "record").click()
            time.sleep(1)
            d.save_screenshot(str(a.out / "1_start.png"))
            for i, p in enumerate(a.prompts, start=1):
                box = d.find_element(By.ID, "prompt")
                box.clear()
                box.send_keys(p)
                d.find_element(By.ID, "send").click()
                wait.until(lambda d, i=i: len(d.find_elements(By.CSS_SELECTOR, "#decisions tr")) == i)
                time.sleep(1.5)
                d.save_screenshot(str(a.out / f"{i + 1}_after_prompt_{i}.png"))
            d.find_element(By.ID, "success").click()
            time.sleep(2)
            d.save_screenshot(str(a.out / f"{len(a.prompts) + 2}_labelled.png"))
        finally:
            d.quit()
    print("wrote", sorted(p.name for p in a.out.glob("*.png")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
