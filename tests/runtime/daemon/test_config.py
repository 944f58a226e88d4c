"""The daemon's YAML config: validated at load, every error naming its field; the model is refused before any device opens."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import pytest
import yaml

from hal.errors import ConfigError
from runtime.daemon.config import (
    DEFAULT_MODEL_PATH,
    is_loopback,
    load_config,
    parse_bind,
    sim_config,
)

ROBOT: dict[str, Any] = {
    "gripper": {"type": "robotiq", "port": "/dev/serial/by-id/usb-FTDI-if00-port0", "poll_hz": 50},
    "tactile": {"type": "takktile", "bus": "can:slcan:/dev/ttyACM0"},
    "camera": {"type": "sim"},
    "arm": {"type": "sim"},
    "model": {"path": "models/my.onnx"},
    "log": {"dir": "grasps"},
    "selection": {"threshold": 0.6, "max_attempts": 4},
    "executor": {"mode": "pinch", "lift_height_m": 0.3},
    "camera_override": {"T_world_camera": [[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, 0.8], [0, 0, 0, 1]],
                        "intrinsics": {"width": 640, "height": 480, "K": [[615, 0, 320], [0, 615, 240], [0, 0, 1]]}},
}


def write(tmp_path: Path, doc: Any) -> Path:
    p = tmp_path / "daemon.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def field_of(tmp_path: Path, doc: Any) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, doc))
    return info.value.field


def test_a_complete_config_loads_with_paths_relative_to_the_file(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, ROBOT))
    assert cfg.model.path == str(tmp_path / "models/my.onnx") and cfg.log.dir == str(tmp_path / "grasps")
    assert cfg.selection.threshold == 0.6 and cfg.executor.lift_height_m == 0.3 and cfg.executor.mode.name == "PINCH"
    assert (cfg.selection.task_blend, cfg.selection.task_weight) == ("product", 0.7)  # the validated ranking by default
    assert cfg.api.host == "127.0.0.1" and cfg.api.port == 8080  # loopback by default
    assert cfg.validate_device("gripper").poll_hz == 50
    assert cfg.camera_override.pose()[2, 3] == 0.8 and cfg.source == "sim" and not cfg.all_sim and cfg.uses_sim
    assert set(cfg.devices) == {"gripper", "tactile", "camera", "arm"} and cfg.T_wrist_camera is None


def _with(path: str, value: Any) -> dict[str, Any]:
    import copy

    doc = copy.deepcopy(ROBOT)
    *parents, leaf = path.split(".")
    node = doc
    for p in parents:
        node = node.setdefault(p, {})
    if value is ...:
        del node[leaf]
    else:
        node[leaf] = value
    return doc


@pytest.mark.parametrize("path,value,field", [
    ("gripper.prot", "/dev/ttyUSB0", "gripper.prot"),  # typo: unknown field, with a hint
    ("gripper.timeout_s", -1, "gripper.timeout_s"),
    ("tactile.bus", "usb:3", "tactile.bus"),
    ("arm", ..., "arm"),
    ("camera.type", "kinect", "camera.type"),
    ("wrist", {"type": "sim"}, "wrist"),
    ("hand_eye", {"T_wrist_camera": [[1, 0], [0, 1]]}, "hand_eye.T_wrist_camera"),
    ("api.bind", "127.0.0.1:99999", "api.bind"),
    ("api.bind", "0.0.0.0:8080", "api.token"),  # off loopback without a token
    ("api.token", "short", "api.token"),
    ("selection.strategy", "greedy", "selection.strategy"),
    ("selection.task_blend", "max", "selection.task_blend"),
    ("executor.lift_height_m", 3.0, "executor.lift_height_m"),
    ("health.probe_period_s", 0, "health.probe_period_s"),
    ("health.stale_after_s", 0.2, "health.stale_after_s"),  # below the probe period
    ("camera_override.intrinsics", {"width": 640, "height": 480, "K": [[0, 0, 0], [0, 0, 0], [0, 0, 1]]},
     "camera_override.intrinsics.K"),
    ("camera_override.T_world_camera", [[1, 0], [0, 1]], "camera_override.T_world_camera"),
    ("planner", {"friction_coefficient": 0.5}, "planner.type"),
    ("sim.world", {"split": "both"}, "sim.world.split"),
    ("log.durable", "yes", "log.durable"),
    # issue 19, defect 15: strict types, finite numbers; defect 13: visible ASCII tokens
    ("api.max_wait_s", float("inf"), "api.max_wait_s"),
    ("api.max_wait_s", "30", "api.max_wait_s"),
    ("api.model_dir", 5, "api.model_dir"),
    ("api.token_file", 5, "api.token_file"),
    ("api.token", "pässwörd-1234", "api.token"),
    ("api.token", "with a space", "api.token"),
    ("api.token", 123456789, "api.token"),
    ("api.header_timeout_s", float("inf"), "api.header_timeout_s"),
    ("api.worker_call_timeout_s", 0, "api.worker_call_timeout_s"),
    ("api.max_connections", True, "api.max_connections"),
    ("api.max_body_bytes", 10, "api.max_body_bytes"),
    ("api.allowed_origins", ["https://robot.example/"], "api.allowed_origins"),
    ("api.allowed_hosts", "robot.lan", "api.allowed_hosts"),
    ("model.max_file_bytes", "1GB", "model.max_file_bytes"),
    ("health.probe_period_s", float("inf"), "health.probe_period_s"),
    ("sim.hold_s", float("inf"), "sim.hold_s"),
    ("ranker.path", "", "ranker.path"),
    ("ranker.intra_op_threads", 0, "ranker.intra_op_threads"),
])
def test_errors_name_the_field(tmp_path: Path, path: str, value: Any, field: str) -> None:
    assert field_of(tmp_path, _with(path, value)) == field


def test_unknown_field_suggests_the_close_one(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, _with("gripper.prot", "/dev/ttyUSB0")))
    assert "did you mean 'port'" in str(info.value)


def test_empty_missing_and_invalid_files(tmp_path: Path) -> None:
    (tmp_path / "empty.yaml").write_text("")
    with pytest.raises(ConfigError, match="empty"):
        load_config(tmp_path / "empty.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")
    (tmp_path / "bad.yaml").write_text("devices: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(tmp_path / "bad.yaml")
    (tmp_path / "list.yaml").write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(tmp_path / "list.yaml")


def test_off_loopback_with_a_token_or_token_file(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, _with("api.bind", "0.0.0.0:9000") | {"api": {"bind": "0.0.0.0:9000", "token": "s3cret-token"}}))
    assert cfg.api.resolved_token() == "s3cret-token"
    (tmp_path / "token").write_text("from-a-file-token\n")
    (tmp_path / "token").chmod(0o600)
    cfg = load_config(write(tmp_path, {**ROBOT, "api": {"bind": "[::]:9000", "token_file": "token"}}))
    assert cfg.api.host == "::" and cfg.api.resolved_token() == "from-a-file-token"


def test_command_line_overrides_merge_before_validation(tmp_path: Path) -> None:
    from runtime.commands.daemon import build_config

    p = write(tmp_path, _with("api.bind", "0.0.0.0:9000"))  # invalid alone (no token) ...
    args = argparse.Namespace(sim=False, config=str(p), bind=None, token="cli-token-123", model="m.onnx", log_dir=None, seed=None,
                                    regime=None, objects_dir=None)
    cfg = build_config(args)  # ... valid with the token from the command line
    assert cfg.api.token == "cli-token-123" and Path(cfg.model.path).is_absolute() and cfg.model.path.endswith("m.onnx")
    sim = build_config(argparse.Namespace(sim=True, config=None, bind="127.0.0.1:0", token=None, model=None, log_dir=None, seed=7,
                                         regime=None, objects_dir=None))
    assert sim.all_sim and sim.sim.seed == 7 and sim.model.path == str(DEFAULT_MODEL_PATH) and sim.api.port == 0


def test_sim_config_defaults() -> None:
    cfg = sim_config()
    assert cfg.all_sim and cfg.source == "sim" and cfg.sim.world_config().split == "test"
    assert cfg.api.bind == "127.0.0.1:8080" and cfg.api.token is None


@pytest.mark.parametrize("bind,host,port", [("127.0.0.1:8080", "127.0.0.1", 8080), ("[::1]:0", "::1", 0),
                                            ("localhost", "localhost", 8080)])
def test_parse_bind(bind: str, host: str, port: int) -> None:
    assert parse_bind(bind) == (host, port)


def test_loopback() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost") and is_loopback("127.5.0.1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2") and not is_loopback("robot.local")


def test_the_daemon_refuses_a_missing_or_invalid_model(tmp_path: Path, daemon_models: dict[str, Path]) -> None:
    from policy.predictor import PredictorError
    from runtime.daemon.service import DaemonService, load_model

    missing = sim_config({"model": {"path": str(tmp_path / "vtgrasp-default.onnx")}, "log": {"dir": str(tmp_path / "log")}})
    with pytest.raises(ConfigError) as info:
        DaemonService(missing)
    assert info.value.field == "model.path" and "no model file" in str(info.value)
    (tmp_path / "junk.onnx").write_bytes(b"\x08\x07junk")
    with pytest.raises(PredictorError):
        load_model(tmp_path / "junk.onnx", task_maps_available=True)
    with pytest.raises(ConfigError, match="task channel"):
        load_model(daemon_models["task"], task_maps_available=False)  # a real camera has no task heat maps
    assert load_model(daemon_models["task"], task_maps_available=True).scorer.needs_task_map


def test_cli_exits_2_on_a_missing_model(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from runtime.cli import main

    code = main(["daemon", "--sim", "--model", str(tmp_path / "none.onnx"), "--log-dir", str(tmp_path / "log"),
                 "--bind", "127.0.0.1:0"])
    assert code == 2 and "model.path" in capsys.readouterr().err


def test_a_hand_eye_result_written_by_the_calibration_is_read(tmp_path: Path) -> None:
    """`vtgrasp calibrate hand-eye --write` stores eye-to-hand as camera.T_world_camera (the camera backend's own field)
    and eye-in-hand as hand_eye.T_wrist_camera; the daemon's config takes both layouts as they are written."""
    import copy

    T = [[1, 0, 0, 0.0], [0, 1, 0, -0.04], [0, 0, 1, 0.07], [0, 0, 0, 1]]
    doc = copy.deepcopy(ROBOT)
    del doc["camera_override"]
    doc["hand_eye"] = {"setup": "eye_in_hand", "method": "park", "n_samples": 12, "residual": {"translation_rms_m": 0.001},
                       "T_wrist_camera": T}
    cfg = load_config(write(tmp_path, doc))
    assert cfg.T_wrist_camera[1, 3] == -0.04
    doc["camera_override"] = {"T_world_camera": T}
    assert field_of(tmp_path, doc) == "camera_override.T_world_camera"  # fixed and eye-in-hand at once


def test_the_daemon_refuses_a_ranker_that_is_missing_or_reads_touch_before_opening_anything(
        tmp_path: Path, daemon_models: dict[str, Path]) -> None:
    import threading

    from runtime.daemon.service import DaemonService

    threads = {t.name for t in threading.enumerate()}
    log_dir = tmp_path / "log"
    for ranker, why in ((tmp_path / "absent.onnx", "no model file"), (daemon_models["plain"], "taxel channels")):
        cfg = sim_config({"model": {"path": str(daemon_models["plain"])}, "log": {"dir": str(log_dir)},
                          "ranker": {"path": str(ranker)}})
        with pytest.raises(ConfigError) as info:
            DaemonService(cfg)
        assert info.value.field == "ranker.path" and why in str(info.value) and "fix:" in str(info.value)
    assert not log_dir.exists() and {t.name for t in threading.enumerate()} <= threads  # nothing opened, nothing started
    assert sim_config().ranker.path is None  # off unless configured: the planner's order


def test_the_sim_daemon_ranks_with_a_depth_only_model(tmp_path: Path, daemon_models: dict[str, Path]) -> None:
    from runtime.daemon.config import DEFAULT_RANKER_PATH
    from runtime.daemon.service import DaemonService
    from tests.runtime.daemon.conftest import sim_overrides

    # the shipped ranker (trained on realistic-regime sim grasps, models/README.md) in the sim daemon
    cfg = sim_config(sim_overrides(daemon_models["commit"], tmp_path / "grasps", ranker={"path": str(DEFAULT_RANKER_PATH)}))
    service = DaemonService(cfg)
    try:
        assert service.ranker is not None and not service.ranker.sees_touch
        service.start()
        assert service.wait_ready(240)
        job = service.submit_grasp("carry", seed=105)
        assert job.done.wait(240), "the grasp did not finish"
        assert job.outcome != "error", job.reason
        assert service._selector().ranker is service.ranker  # the loop the job ran ranks with it (order: test_selection)
        tried = [a for a in job.result["attempts"] if a.get("skipped") is None]
        assert tried and tried[0]["candidate"]["rank"] == 0  # the committing model lifts the ranking's first candidate
    finally:
        service.shutdown()
