"""Fixtures of the daemon tests: small exported models (once per session) and a config builder."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.runtime.daemon.helpers import export_untrained_model


@pytest.fixture(scope="session")
def daemon_models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("daemon_models")
    return {
        "plain": export_untrained_model(d / "plain.onnx", seed=0),
        "commit": export_untrained_model(d / "commit.onnx", seed=1, threshold=0.0),  # commits every closed grasp
        "reject": export_untrained_model(d / "reject.onnx", seed=2, threshold=1.0),  # a sigmoid never reaches 1: rejects all
        "task": export_untrained_model(d / "task.onnx", encoder={"task_channel": True}, task_head=True),
        "dir": d,
    }


def sim_overrides(model_file: Path, log_dir: Path, /, **sections: Any) -> dict[str, Any]:
    """Overrides for runtime.daemon.config.sim_config: the model, the log, an ephemeral loopback port, quick probes."""
    out: dict[str, Any] = {
        "model": {"path": str(model_file)},
        "log": {"dir": str(log_dir), "durable": False},
        "api": {"bind": "127.0.0.1:0"},
        "health": {"probe_period_s": 0.1, "camera_probe_period_s": 30.0},
        # the simulator's own task maps, as the daemon tests always had: they need no task-map model file
        "task_map": {"source": "ground_truth"},
    }
    for k, v in sections.items():
        out[k] = {**out.get(k, {}), **v}
    return out
