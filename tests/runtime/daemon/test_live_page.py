"""The live page in a real browser: headless Chromium (Debian's ``chromium`` + ``chromium-driver``, installed by
scripts/install-system-deps.sh) driven by selenium against a sim daemon, behind a token.

The page must obey the API's token rule (401 without it); the browser sends the token on every request (the DevTools
protocol's extra headers, as a proxy in front of the daemon would). The test loads the page, asks for a grasp over the API,
waits for the attempt to appear with its pictures, checks the elements, saves a screenshot and checks it is not blank.
It fails when the page shows no attempt. ``VTGRASP_WRITE_DOCS_SCREENSHOT=1`` also writes docs/live-page.png.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest

from runtime.daemon.config import sim_config
from runtime.daemon.server import ServerThread
from tests.runtime.daemon.conftest import sim_overrides
from tests.runtime.daemon.helpers import eventually

pytestmark = pytest.mark.sim

TOKEN = "live-page-token"
REPO = Path(__file__).resolve().parents[3]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


def browser(width: int = 1400, height: int = 1100) -> Any:
    """Headless Chromium from the system packages (no browser download: selenium is given both executables)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    for exe, pkg in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromium-driver")):
        if not os.access(exe, os.X_OK):
            pytest.fail(f"{exe} is missing: install Debian's {pkg} (bash scripts/install-system-deps.sh)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", f"--window-size={width},{height}",
                "--hide-scrollbars"):
        opts.add_argument(arg)
    return webdriver.Chrome(options=opts, service=Service(executable_path=CHROMEDRIVER))


def assert_not_blank(png: Path) -> None:
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 200, f"unreadable screenshot {png}"
    colours = np.unique(img.reshape(-1, 3) // 8, axis=0)
    assert float(img.std()) > 10.0 and len(colours) > 50, f"the screenshot {png} is blank ({len(colours)} colours)"


@pytest.fixture(scope="module")
def daemon(daemon_models: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    log_dir = tmp_path_factory.mktemp("live") / "grasps"
    # the "commit" model commits every closed grasp, so the first attempt is the chosen one. One process (the relay of the
    # views across the worker's pipe is exercised by tests/runtime/test_wheel_install.py's split daemon)
    cfg = sim_config(sim_overrides(daemon_models["commit"], log_dir, api={"token": TOKEN}, selection={"max_attempts": 2},
                                   sim={"seed": 103}))
    server = ServerThread(cfg).start()
    client = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0)
    try:
        eventually(lambda: client.get("/status").json()["state"] in ("ready", "degraded"), timeout_s=240, poll_s=0.2)
        yield {"server": server, "client": client, "url": server.url}
    finally:
        client.close()
        server.stop()


def test_the_page_obeys_the_token_rule(daemon: dict[str, Any]) -> None:
    for path in ("/", "/live/state", "/static/live.js", "/live/pictures/1/scene.png"):
        assert httpx.get(daemon["url"] + path, timeout=10.0).status_code == 401, path
    page = daemon["client"].get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "/static/live.js" in page.text and "http" not in page.text.split("<body>")[1]  # nothing from elsewhere (no CDN)
    assert daemon["client"].get("/static/nope.js").status_code == 404
    assert daemon["client"].get("/live/pictures/999999/scene.png").status_code == 404


def test_the_live_page_shows_a_grasp_as_it_happens(daemon: dict[str, Any], tmp_path: Path) -> None:
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    drv = browser()
    try:
        drv.execute_cdp_cmd("Network.enable", {})
        drv.execute_cdp_cmd("Network.setExtraHTTPHeaders", {"headers": {"Authorization": f"Bearer {TOKEN}"}})
        drv.get(daemon["url"] + "/")
        WebDriverWait(drv, 30).until(lambda d: d.find_element(By.ID, "state").text in ("ready", "degraded"))
        assert drv.find_element(By.ID, "no-attempts").is_displayed()
        rows = drv.find_elements(By.CSS_SELECTOR, "#health tbody tr[data-device]")
        assert {r.get_attribute("data-device") for r in rows} >= {"gripper", "tactile", "camera", "arm"}

        r = daemon["client"].post("/grasps", json={"task": "carry", "seed": 103})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        try:  # the page refreshes by itself: the attempt shows up without a reload
            WebDriverWait(drv, 240, poll_frequency=0.5).until(
                lambda d: d.find_elements(By.CSS_SELECTOR, "article.attempt img.scene"))
        except TimeoutException:
            pytest.fail("the page shows no attempt: " + drv.find_element(By.ID, "attempts").text[:500])
        job = daemon["client"].get(f"/grasps/{job_id}").json()
        assert job["state"] == "done" and job["outcome"] in ("success", "failure"), job
        closed = [a for a in job["attempts"] if a["skipped"] is None]
        assert closed, f"the grasp closed no candidate: {job['reason']}"

        cards = drv.find_elements(By.CSS_SELECTOR, "article.attempt")
        assert len(cards) == len(job["attempts"])
        first = cards[-1]  # newest first: the request's first attempt is the last card
        assert job_id in first.text and "task carry" in first.text
        p = closed[0]["success_probability"]
        assert first.find_element(By.CSS_SELECTOR, ".p-success").text == f"P(success) {p:.2f}"
        assert first.find_element(By.CSS_SELECTOR, ".threshold").text == "threshold 0.00"  # the commit model's
        assert first.find_element(By.CSS_SELECTOR, ".outcome").text == job["outcome"]
        assert "decision" in first.find_element(By.CSS_SELECTOR, ".latency").text
        if closed[0]["committed"]:
            assert "chosen" in first.get_attribute("class")
        # every picture decoded in the browser: the scene with candidates and gripper, the tactile channels, the task map
        WebDriverWait(drv, 30).until(lambda d: all(d.execute_script("return arguments[0].complete && arguments[0].naturalWidth", i)
                                                   for i in d.find_elements(By.CSS_SELECTOR, "article.attempt img")))
        kinds = {i.get_attribute("class") for i in first.find_elements(By.CSS_SELECTOR, "img")}
        assert kinds == {"scene", "tactile", "task"}
        assert drv.find_element(By.ID, "job").text in ("none", "") or job_id in drv.find_element(By.ID, "job").text

        shot = tmp_path / "live-page.png"
        drv.save_screenshot(str(shot))
        assert_not_blank(shot)
        if os.environ.get("VTGRASP_WRITE_DOCS_SCREENSHOT") == "1":
            shutil.copyfile(shot, REPO / "docs" / "live-page.png")
    finally:
        drv.quit()
