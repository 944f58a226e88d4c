"""run_sim_demo: what `make demo` calls (here with a small exported model); its HTML report opened in headless Chromium."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from policy.dataset import DatasetReader
from runtime.daemon.demo import run_sim_demo
from tests.runtime.daemon.test_live_page import assert_not_blank, browser

pytestmark = pytest.mark.sim


def test_the_demo_grasps_through_the_service_and_writes_pictures(daemon_models: dict[str, Path], tmp_path: Path) -> None:
    summary = run_sim_demo(scenes=2, seed=103, model_path=daemon_models["commit"], out_dir=tmp_path)
    assert summary["scenes"] == 2 and summary["model"].startswith("commit.onnx@")
    assert [g["seed"] for g in summary["grasps"]] == [103, 104] and [g["task"] for g in summary["grasps"]] == ["carry", "pour"]
    assert all(g["outcome"] in ("success", "failure") for g in summary["grasps"])
    closed = sum(g["attempts"] for g in summary["grasps"])
    assert closed >= 1 and summary["attempts"] == closed and summary["decision_ms_p50"] > 0
    inputs = [p for p in summary["pictures"] if p.endswith("-input.png")]
    tactile = [p for p in summary["pictures"] if p.endswith("-tactile.png")]
    assert len(inputs) == closed and len(tactile) == closed
    for p in summary["pictures"]:
        img = cv2.imread(p)
        assert img is not None and img.ndim == 3 and img.shape[0] > 10
    with DatasetReader(summary["log_dir"]) as r:
        assert len(r.attempt_ids()) == closed
    report = Path(summary["report"])
    assert report == tmp_path / "report.html"
    text = report.read_text(encoding="utf-8")
    assert "http" not in text and "src='/" not in text  # self-contained: nothing to fetch
    _open_report_in_the_browser(report, summary, tmp_path)


def _open_report_in_the_browser(report: Path, summary: dict, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    drv = browser()
    try:
        drv.get(report.as_uri())
        rows = drv.find_elements(By.CSS_SELECTOR, "#results tbody tr")
        assert [r.find_elements(By.TAG_NAME, "td")[1].text for r in rows] == [g["task"] for g in summary["grasps"]]
        assert len(drv.find_elements(By.CSS_SELECTOR, "section.scene")) == summary["scenes"]
        imgs = drv.find_elements(By.CSS_SELECTOR, "section.scene img")
        # every closed grasp has its scene (candidates + gripper), tactile and task-map pictures, all decoded
        assert len([i for i in imgs if i.get_attribute("class") == "scene"]) >= summary["attempts"]
        assert all(drv.execute_script("return arguments[0].complete && arguments[0].naturalWidth > 0", i) for i in imgs)
        assert "P(success)" in drv.find_element(By.CSS_SELECTOR, "div.attempt").text
        drv.save_screenshot(str(tmp_path / "report.png"))
        assert_not_blank(tmp_path / "report.png")
    finally:
        drv.quit()


def test_the_demo_refuses_a_missing_model(tmp_path: Path) -> None:
    from hal.errors import ConfigError

    with pytest.raises(ConfigError, match="model.path"):
        run_sim_demo(scenes=1, model_path=tmp_path / "vtgrasp-default.onnx", out_dir=tmp_path)
