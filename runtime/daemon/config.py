"""The daemon's YAML config: validated keyword-only dataclasses, every error naming its field (``gripper.port``).

    gripper:    {type: robotiq, port: /dev/serial/by-id/...}     # the four devices: backends by type string (hal.registry),
    tactile:    {type: takktile, bus: "can:slcan:/dev/ttyACM0"}  # the rest of each section is that backend's config
    camera:     {type: realsense, serial: "...", T_world_camera: [[...]]}
    arm:        {type: ur, host: 192.168.1.10}
    hand_eye:   {...}                                   # written by `vtgrasp calibrate hand-eye --write` (eye-in-hand: T_wrist_camera)
    camera_override: {T_world_camera: null, intrinsics: null}   # for camera backends without their own calibration
    api:        {bind: "127.0.0.1:8080", token: null, token_file: null, model_dir: null}
    model:      {path: models/vtgrasp-default.onnx, intra_op_threads: 1, warmup_runs: 2}
    planner:    {type: pinch, ...}                      # perception.planner (pinch: the default; antipodal: the height-map one)
    selection:  {strategy: touch, threshold: null, max_attempts: 3, ...}   # policy.selection.SelectionConfig
    ranker:     {path: null}                            # a depth-only model that orders candidates before closing
    executor:   {lift_height_m: 0.5, ...}               # policy.executor.ExecutorConfig
    health:     {probe_period_s: 0.5, ...}              # watchdogs (runtime.daemon.health)
    log:        {dir: /var/lib/vtgrasp/grasps, durable: true}
    sim:        {world: {split: test, ...}, seed: 0, hold_s: 0.3}    # used when a device has type "sim"

The device sections sit at the top level, as `vtgrasp calibrate hand-eye --config` expects them, so the calibration is
written straight into the daemon's config. :func:`load_config` reads a file; :func:`sim_config` is the built-in
``vtgrasp daemon --sim`` config. Relative paths in a file are relative to the file's directory. Every device section is
checked against its backend's own config class at load time (importing the backend, so a missing vendor package is
reported here, with its install hint), but no device is opened. docs/deploy.md is the reference.
"""

from __future__ import annotations

import ipaddress
import math
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hal.config import check_int, check_positive, config_from_dict
from hal.errors import ConfigError
from hal.geometry import as_pose
from hal.registry import backends, resolve
from policy.executor import ExecutorConfig
from policy.predictor import MAX_MODEL_FILE_BYTES
from policy.selection import SelectionConfig

REPO_ROOT = Path(__file__).resolve().parents[2]
# the shipped default model, as package data so that a wheel (the robot install, no checkout) carries it; in a checkout
# runtime/daemon/models/vtgrasp-default.onnx is a link to models/vtgrasp-default.onnx, which scripts/build_default_model.sh writes
DEFAULT_MODEL_PATH = Path(__file__).resolve().parent / "models" / "vtgrasp-default.onnx"
DEFAULT_PORT = 8080
CATEGORIES = ("gripper", "tactile", "camera", "arm")


def parse_bind(bind: str, *, field_name: str = "api.bind") -> tuple[str, int]:
    """``"HOST:PORT"`` (``"[::1]:8080"`` for IPv6) -> (host, port). Port 0 asks the OS for a free port."""
    if not isinstance(bind, str) or not bind:
        raise ConfigError(field_name, f"must be 'HOST:PORT', got {bind!r}")
    if bind.startswith("["):
        host, sep, rest = bind[1:].partition("]")
        port_s = rest[1:] if rest.startswith(":") else ""
        if not sep:
            raise ConfigError(field_name, f"unclosed '[' in {bind!r}")
    else:
        host, sep, port_s = bind.rpartition(":")
        if not sep:
            host, port_s = bind, str(DEFAULT_PORT)
    if not host:
        raise ConfigError(field_name, f"no host in {bind!r}", hint="e.g. 127.0.0.1:8080")
    if not port_s.isdigit() or not 0 <= int(port_s) <= 65535:
        raise ConfigError(field_name, f"port must be 0..65535, got {port_s!r}")
    return host, int(port_s)


def check_finite(name: str, value: Any, *, allow_zero: bool = False) -> None:
    """A positive (or zero) finite number: ``.inf`` for a timeout or a wait is a mistake, not "for ever"."""
    check_positive(name, value, allow_zero=allow_zero)
    if not math.isfinite(value):
        raise ConfigError(name, f"must be a finite number, got {value!r}")


def check_optional_str(name: str, value: Any) -> None:
    if value is not None and (not isinstance(value, str) or not value):
        raise ConfigError(name, f"must be a non-empty string (a path) or null, got {value!r}")


MIN_TOKEN_CHARS = 8


def check_token(name: str, token: Any) -> None:
    """At least 8 visible ASCII characters: what every HTTP client can send in a header (latin-1 at best, and the
    vtgrasp CLI sends ASCII), so a token with an accent or a space could never be used."""
    if not isinstance(token, str) or len(token) < MIN_TOKEN_CHARS:
        raise ConfigError(name, f"must be a string of at least {MIN_TOKEN_CHARS} characters")
    if not all("!" <= c <= "~" for c in token):
        raise ConfigError(name, "must be visible ASCII characters only (no spaces, no accents, no control characters)",
                          hint="e.g. python3 -c 'import secrets; print(secrets.token_urlsafe(24))'")


def read_token_file(path: str, *, field_name: str = "api.token_file") -> str:
    """The token in ``path``: refused when the file is missing, unreadable, accessible to every user, or the token is
    invalid (:func:`check_token`). A group-readable file is accepted (``root:vtgrasp 640`` is a sound setup)."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        if not stat.S_ISREG(mode):
            raise ConfigError(field_name, f"{p} is not a regular file")
        if mode & 0o007:
            raise ConfigError(field_name, f"{p} is accessible to every user (mode {stat.S_IMODE(mode):04o}): anyone on the "
                              "computer could read the token", hint=f"chmod 600 {p} (or 640 with the daemon's group)")
        token = p.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(field_name, f"cannot read {p}: {exc}") from exc
    check_token(field_name, token)
    return token


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: treat as reachable from outside


@dataclass(frozen=True, kw_only=True)
class ApiConfig:
    # where the HTTP API listens. Loopback by default: the robot computer's own clients only
    bind: str = f"127.0.0.1:{DEFAULT_PORT}"
    # bearer token every request must carry (Authorization: Bearer <token>); required when bind is off loopback
    token: str | None = None
    # read the token from this file instead (keeps it out of the config; chmod 600)
    token_file: str | None = None
    # PUT /model may only load model files inside this directory (None: any path the daemon can read)
    model_dir: str | None = None
    # how long GET /grasps/{id}?wait_s=... may hold a request open waiting for the result
    max_wait_s: float = 30.0
    # extra Host header names the API answers to when it has no token (a loopback name and the bound address always
    # are): the names a reverse proxy passes on. Without a token, any other Host is refused (DNS rebinding)
    allowed_hosts: tuple[str, ...] = ()
    # extra origins ("https://robot.example") allowed to send state-changing requests besides the daemon's own (the
    # live page): the public origin of a reverse proxy that passes the browser's Origin header on
    allowed_origins: tuple[str, ...] = ()
    # request bodies above this are refused (413) before they are read; the API's bodies are a few hundred bytes
    max_body_bytes: int = 64 * 1024
    # a connection must send a complete request (headers and body) within this, or it is closed (slow or idle clients
    # cannot hold connections open)
    header_timeout_s: float = 10.0
    # open connections beyond this are closed at once
    max_connections: int = 64
    # longest wait of the API process for the worker's answer to one call (a model load with its warm-up); then 504
    worker_call_timeout_s: float = 60.0
    # seconds uvicorn waits for open requests to finish on SIGTERM before cancelling them
    graceful_shutdown_s: float = 2.0
    # niceness added to the worker process (0..19). The API process then wins the CPU when the worker saturates it (the
    # simulator's software renderer takes every core for each frame); keep 0 on a robot whose control loops need the CPU
    worker_nice: int = 0

    def __post_init__(self) -> None:
        host, _ = parse_bind(self.bind, field_name="bind")
        if self.token is not None:
            check_token("token", self.token)
        check_optional_str("token_file", self.token_file)
        check_optional_str("model_dir", self.model_dir)
        if self.token is not None and self.token_file is not None:
            raise ConfigError("token_file", "give token or token_file, not both")
        check_finite("max_wait_s", self.max_wait_s)
        check_finite("graceful_shutdown_s", self.graceful_shutdown_s)
        check_finite("header_timeout_s", self.header_timeout_s)
        check_finite("worker_call_timeout_s", self.worker_call_timeout_s)
        check_int("worker_nice", self.worker_nice, low=0, high=19)
        check_int("max_body_bytes", self.max_body_bytes, low=1024)
        check_int("max_connections", self.max_connections, low=1)
        for name in ("allowed_hosts", "allowed_origins"):
            values = getattr(self, name)
            if not isinstance(values, tuple) or not all(isinstance(v, str) and v and v == v.strip() for v in values):
                raise ConfigError(name, f"must be a list of non-empty strings, got {values!r}")
        for origin in self.allowed_origins:
            if not origin.startswith(("http://", "https://")) or origin.endswith("/"):
                raise ConfigError("allowed_origins", f"an origin is 'scheme://host[:port]' with no path, got {origin!r}")

    @property
    def host(self) -> str:
        return parse_bind(self.bind)[0]

    @property
    def port(self) -> int:
        return parse_bind(self.bind)[1]

    def resolved_token(self) -> str | None:
        """The token (read from ``token_file`` when given: see :func:`read_token_file`). The daemon calls this before it
        starts anything, so a bad token file exits 2 at once."""
        if self.token_file is None:
            return self.token
        return read_token_file(self.token_file)


@dataclass(frozen=True, kw_only=True)
class CameraCalibration:
    # the camera's pose in the world (robot base) frame, 4x4 row-major; None: what the camera backend reports
    # (its own config's T_world_camera, from `vtgrasp calibrate hand-eye`)
    T_world_camera: tuple[tuple[float, ...], ...] | None = None
    # {width, height, K (3x3), dist (k1 k2 p1 p2 k3)}; None: the intrinsics the camera reports (factory calibration)
    intrinsics: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.T_world_camera is not None:
            try:
                as_pose(np.asarray(self.T_world_camera, dtype=np.float64), name="T_world_camera")
            except (TypeError, ValueError) as exc:
                raise ConfigError("T_world_camera", f"must be a 4x4 pose: {exc}") from exc
        if self.intrinsics is not None:
            from hal.types import CameraIntrinsics

            if not isinstance(self.intrinsics, Mapping):
                raise ConfigError("intrinsics", "must be a mapping {width, height, K, dist}")
            missing = [k for k in ("width", "height", "K") if k not in self.intrinsics]
            if missing:
                raise ConfigError(f"intrinsics.{missing[0]}", "is required")
            try:
                CameraIntrinsics.from_dict(dict(self.intrinsics))
            except ConfigError as exc:
                raise ConfigError(f"intrinsics.{exc.field}", str(exc).split(": ", 1)[-1]) from exc
            except (TypeError, ValueError) as exc:
                raise ConfigError("intrinsics", str(exc)) from exc

    def pose(self) -> Any:
        return None if self.T_world_camera is None else as_pose(np.asarray(self.T_world_camera, dtype=np.float64))


@dataclass(frozen=True, kw_only=True)
class ModelConfig:
    # the exported ONNX model (policy/training/export.py); the daemon refuses to start without a valid one
    path: str = str(DEFAULT_MODEL_PATH)
    # onnxruntime threads per inference; 1 leaves the other cores to the device threads
    intra_op_threads: int = 1
    # inferences at load, so the first grasp pays no allocation cost
    warmup_runs: int = 2
    # model files above this are refused before they are read (PUT /model included); the shipped model is under 1 MB
    max_file_bytes: int = MAX_MODEL_FILE_BYTES

    def __post_init__(self) -> None:
        if not isinstance(self.path, str) or not self.path:
            raise ConfigError("path", "is required")
        for name in ("intra_op_threads", "warmup_runs"):
            v = getattr(self, name)
            check_int(name, v, low=1 if name == "intra_op_threads" else 0)
        check_int("max_file_bytes", self.max_file_bytes, low=1)


# the shipped task-map model (policy.taskmap), package data beside the default model (a link to models/ in a checkout)
DEFAULT_TASKMAP_PATH = Path(__file__).resolve().parent / "models" / "vtgrasp-taskmap.onnx"
TASK_MAP_SOURCES = ("none", "ground_truth", "model")


@dataclass(frozen=True, kw_only=True)
class TaskMapConfig:
    # where the task heat maps come from that rank candidates and feed a task-channel model: "model" (the task-map
    # network on the camera's depth frame, as on the robot), "ground_truth" (the sim camera's part labels: for scoring
    # and ablations, sim camera only), "none" (task-blind ranking; task-channel models are then refused)
    source: str = "model"
    # the task-map model (vtgrasp taskmap export) used when source is "model"; opened and checked at start
    model_path: str = str(DEFAULT_TASKMAP_PATH)
    # onnxruntime threads for one frame; 1 leaves the other cores to the device threads
    intra_op_threads: int = 1

    def __post_init__(self) -> None:
        if self.source not in TASK_MAP_SOURCES:
            raise ConfigError("source", f"must be one of {list(TASK_MAP_SOURCES)}, got {self.source!r}")
        if not isinstance(self.model_path, str) or not self.model_path:
            raise ConfigError("model_path", "is required")
        check_int("intra_op_threads", self.intra_op_threads, low=1)


# the shipped depth-only ranking model (models/README.md), package data beside the default model; off unless configured
DEFAULT_RANKER_PATH = Path(__file__).resolve().parent / "models" / "vtgrasp-ranker.onnx"


@dataclass(frozen=True, kw_only=True)
class RankerConfig:
    # a depth-only grasp model (`vtgrasp train --representation none`, exported) that orders the planner's candidates by
    # its P(success) before any closes, as GQ-CNN does (policy.selection.GraspSelector ranker); null: the planner's order.
    # In closed loop under the realistic regime it lifted the top candidate's hold rate from 0.75 to 0.90
    # (docs/benchmarks.md); opened and checked at start, a model that reads taxel channels is refused. The shipped one:
    # DEFAULT_RANKER_PATH (vtgrasp-ranker.onnx)
    path: str | None = None
    intra_op_threads: int = 1

    def __post_init__(self) -> None:
        if self.path is not None and (not isinstance(self.path, str) or not self.path):
            raise ConfigError("path", "must be the path of an ONNX model, or null")
        check_int("intra_op_threads", self.intra_op_threads, low=1)


@dataclass(frozen=True, kw_only=True)
class HealthConfig:
    # idle devices are probed this often (gripper status, a tactile frame); the worker that owns the devices does it
    probe_period_s: float = 0.5
    # the camera is probed less often (a capture costs a frame, in sim a render)
    camera_probe_period_s: float = 5.0
    # a device with no successful probe or operation for this long is reported stale (degraded) by the watchdog thread,
    # which also catches a worker stuck inside a device call (the camera: this plus its probe period)
    stale_after_s: float = 3.0
    # longest wait for one tactile frame in a probe; none in time = stale tactile frames (fault)
    tactile_timeout_s: float = 0.3
    # longest wait for a camera frame in a probe
    camera_timeout_s: float = 3.0
    # tactile frames lost on the link (sequence gaps) above this fraction of the recent frames: degraded
    max_dropped_fraction: float = 0.05
    # how many recent tactile frames the dropped fraction is computed over
    drop_window_frames: int = 200
    # a device that failed (disconnected, timed out) is closed and reconnected at most this often
    reconnect_period_s: float = 2.0
    # the watchdog thread's period
    watchdog_period_s: float = 0.25

    def __post_init__(self) -> None:
        for name in ("probe_period_s", "camera_probe_period_s", "stale_after_s", "tactile_timeout_s", "camera_timeout_s",
                     "reconnect_period_s", "watchdog_period_s"):
            check_finite(name, getattr(self, name))
        if not 0.0 <= self.max_dropped_fraction <= 1.0 or math.isnan(self.max_dropped_fraction):
            raise ConfigError("max_dropped_fraction", f"must be in [0, 1], got {self.max_dropped_fraction!r}")
        check_int("drop_window_frames", self.drop_window_frames, low=1)
        if self.stale_after_s <= self.probe_period_s:
            raise ConfigError("stale_after_s", f"must exceed probe_period_s ({self.probe_period_s} s), or idle devices read as stale")

    def stale_limits(self) -> dict[str, float]:
        """Per device: no success for this long = stale (the camera is probed less often, so it gets its period on top)."""
        return {"gripper": self.stale_after_s, "tactile": self.stale_after_s, "arm": self.stale_after_s,
                "camera": self.stale_after_s + self.camera_probe_period_s}


@dataclass(frozen=True, kw_only=True)
class LogConfig:
    # the dataset directory every attempt is logged into (policy.dataset format; created when missing)
    dir: str = "runs/daemon"
    # fsync every commit: a power cut loses nothing committed (one attempt per few seconds: the fsync is free)
    durable: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.dir, str) or not self.dir:
            raise ConfigError("dir", "is required")
        if not isinstance(self.durable, bool):
            raise ConfigError("durable", f"must be true or false, got {self.durable!r}")


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    # hal.sim.config.SimWorldConfig fields (the scene distribution); "test" draws held-out objects only
    world: Mapping[str, Any] = field(default_factory=lambda: {"split": "test"})
    # scene seed of the first grasp request that names none; later ones count up
    seed: int = 0
    # simulated seconds the object must stay in the hand after the lift for the oracle to call it held
    hold_s: float = 0.3

    def __post_init__(self) -> None:
        check_int("seed", self.seed, low=0)
        check_finite("hold_s", self.hold_s, allow_zero=True)
        if not isinstance(self.world, Mapping):
            raise ConfigError("world", "must be a mapping of SimWorldConfig fields")

    def world_config(self) -> Any:
        from hal.sim.config import SimWorldConfig

        return config_from_dict(SimWorldConfig, dict(self.world), path="sim.world")


@dataclass(frozen=True, kw_only=True)
class DaemonConfig:
    # the four devices, each a backend's config with its `type` (hal.registry): the same sections `vtgrasp calibrate
    # hand-eye --config` reads and writes (it stores the eye-to-hand result as camera.T_world_camera)
    gripper: Mapping[str, Any] | None = None
    tactile: Mapping[str, Any] | None = None
    camera: Mapping[str, Any] | None = None
    arm: Mapping[str, Any] | None = None
    # written by `vtgrasp calibrate hand-eye --write`: the summary of the calibration, and for an eye-in-hand camera its
    # pose on the wrist (T_wrist_camera), which the daemon then uses: T_world_camera = T_world_wrist @ T_wrist_camera
    hand_eye: Mapping[str, Any] | None = None
    # overrides of the camera's extrinsics / intrinsics for backends that carry none of their own
    camera_override: CameraCalibration = field(default_factory=CameraCalibration)
    api: ApiConfig = field(default_factory=ApiConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    planner: Mapping[str, Any] = field(default_factory=lambda: {"type": "pinch"})
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    task_map: TaskMapConfig = field(default_factory=TaskMapConfig)
    ranker: RankerConfig = field(default_factory=RankerConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    health: HealthConfig = field(default_factory=HealthConfig)
    log: LogConfig = field(default_factory=LogConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    # at start, unless the gripper holds an object: activate the gripper, open it and tare the taxels with the pads free
    # (the simulated array tares itself on every new scene)
    tare_on_start: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.tare_on_start, bool):
            raise ConfigError("tare_on_start", f"must be true or false, got {self.tare_on_start!r}")
        for cat in CATEGORIES:
            if getattr(self, cat) is None:
                raise ConfigError(cat, "is required", hint=f"a mapping with a 'type', one of {sorted(backends(cat))}")
            self.validate_device(cat)
        if self.hand_eye is not None:
            if not isinstance(self.hand_eye, Mapping):
                raise ConfigError("hand_eye", "must be the mapping `vtgrasp calibrate hand-eye --write` stores")
            if self.hand_eye.get("T_wrist_camera") is not None:
                try:
                    as_pose(np.asarray(self.hand_eye["T_wrist_camera"], dtype=np.float64), name="hand_eye.T_wrist_camera")
                except (TypeError, ValueError) as exc:
                    raise ConfigError("hand_eye.T_wrist_camera", f"must be a 4x4 pose: {exc}") from exc
                if self.camera_override.T_world_camera is not None:
                    raise ConfigError("camera_override.T_world_camera", "conflicts with hand_eye.T_wrist_camera (eye-in-hand)")
        if not isinstance(self.planner, Mapping) or "type" not in self.planner:
            raise ConfigError("planner.type", "is required", hint="e.g. pinch (or antipodal)")
        if self.uses_sim:
            self.sim.world_config()
        if self.task_map.source == "ground_truth" and self.device_type("camera") != "sim":
            raise ConfigError("task_map.source", "ground-truth task maps exist only with a simulated camera",
                              hint='use "model" (the task-map network) or "none" on the robot')
        host = self.api.host
        if not is_loopback(host) and self.api.token is None and self.api.token_file is None:
            raise ConfigError("api.token", f"binding to {host} (off loopback) requires a token",
                              hint="set api.token_file (or pass --token), or bind 127.0.0.1")

    @property
    def devices(self) -> dict[str, Mapping[str, Any]]:
        """The four device sections by category."""
        out: dict[str, Mapping[str, Any]] = {}
        for cat in CATEGORIES:
            section = getattr(self, cat)
            assert section is not None
            out[cat] = section
        return out

    @property
    def T_wrist_camera(self) -> Any:
        """The eye-in-hand camera's pose on the wrist from the hand-eye calibration, or None."""
        if self.hand_eye is None or self.hand_eye.get("T_wrist_camera") is None:
            return None
        return as_pose(np.asarray(self.hand_eye["T_wrist_camera"], dtype=np.float64))

    def validate_device(self, category: str) -> Any:
        """The backend's validated config object (imports the backend module, opens nothing)."""
        section = getattr(self, category)
        if not isinstance(section, Mapping):
            raise ConfigError(category, f"must be a mapping with a 'type', got {type(section).__name__}")
        if "type" not in section:
            raise ConfigError(f"{category}.type", "is required", hint=f"one of {sorted(backends(category))}")
        fields = dict(section)
        type_name = str(fields.pop("type"))
        return config_from_dict(resolve(category, type_name).config_class, fields, path=category)

    @property
    def task_maps_available(self) -> bool:
        """A task heat map comes with every frame (task_map.source), so task-channel models can run."""
        return self.task_map.source == "model" or (self.task_map.source == "ground_truth" and self.device_type("camera") == "sim")

    def device_type(self, category: str) -> str:
        return str(self.devices[category]["type"])

    @property
    def uses_sim(self) -> bool:
        return any(self.device_type(c) == "sim" for c in CATEGORIES)

    @property
    def all_sim(self) -> bool:
        return all(self.device_type(c) == "sim" for c in CATEGORIES)

    @property
    def source(self) -> str:
        """The dataset's observation source: "sim" when the camera is simulated, else "real"."""
        return "sim" if self.device_type("camera") == "sim" else "real"


def _resolve_paths(data: dict[str, Any], base: Path) -> dict[str, Any]:
    """Relative file paths of a config file are relative to the file's directory."""
    out = dict(data)

    def fix(section: str, key: str) -> None:
        sec = out.get(section)
        if isinstance(sec, Mapping) and isinstance(sec.get(key), str) and sec[key] and not os.path.isabs(sec[key]):
            out[section] = {**sec, key: str(base / sec[key])}

    fix("model", "path")
    fix("task_map", "model_path")
    fix("ranker", "path")
    fix("log", "dir")
    fix("api", "token_file")
    fix("api", "model_dir")
    return out


def config_from_mapping(data: Mapping[str, Any], *, base_dir: Path | None = None) -> DaemonConfig:
    """Validate a parsed config document (YAML or JSON)."""
    if not isinstance(data, Mapping):
        raise ConfigError("config", f"the top level must be a mapping, got {type(data).__name__}")
    doc = dict(data)
    if base_dir is not None:
        doc = _resolve_paths(doc, base_dir)
    return config_from_dict(DaemonConfig, doc)


def load_config(path: str | Path, *, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> DaemonConfig:
    """Read and validate a YAML config file. ``overrides`` ({section: {field: value}}, e.g. from the command line, with
    paths relative to the working directory) are merged into the file's sections before validation."""
    data, base = read_config_file(path)
    return config_from_mapping(merge_overrides(_resolve_paths(data, base), overrides))


def merge_overrides(data: Mapping[str, Any], overrides: Mapping[str, Mapping[str, Any]] | None) -> dict[str, Any]:
    out = dict(data)
    for section, values in (overrides or {}).items():
        base = out.get(section) or {}
        if not isinstance(base, Mapping):
            raise ConfigError(section, f"must be a mapping, got {type(base).__name__}")
        out[section] = {**base, **values}
    return out


def read_config_file(path: str | Path) -> tuple[dict[str, Any], Path]:
    """The parsed YAML document of ``path`` and the directory its relative paths are relative to."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("--config", f"cannot read {p}: {exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError("--config", f"{p} is not valid YAML: {exc}") from exc
    if data is None:
        raise ConfigError("gripper", f"{p} is empty", hint="see docs/deploy.md for a complete example")
    if not isinstance(data, Mapping):
        raise ConfigError("config", f"the top level of {p} must be a mapping, got {type(data).__name__}")
    return dict(data), p.resolve().parent


SIM_DEVICES: dict[str, dict[str, Any]] = {c: {"type": "sim"} for c in CATEGORIES}
SIM_WORKER_NICE = 10


def sim_config(overrides: Mapping[str, Mapping[str, Any]] | None = None) -> DaemonConfig:
    """The built-in ``vtgrasp daemon --sim`` config: every device simulated, the shipped default model, held-out scenes,
    the worker process niced (the software renderer saturates the CPU for every frame; the API must still answer).
    ``overrides``: {section: {field: value}} merged in before validation (``{"model": {"path": ...}}``)."""
    return config_from_mapping(merge_overrides({**SIM_DEVICES, "api": {"worker_nice": SIM_WORKER_NICE}}, overrides))


__all__ = [
    "CATEGORIES",
    "DEFAULT_MODEL_PATH",
    "ApiConfig",
    "CameraCalibration",
    "DaemonConfig",
    "HealthConfig",
    "LogConfig",
    "ModelConfig",
    "SimConfig",
    "TaskMapConfig",
    "config_from_mapping",
    "is_loopback",
    "load_config",
    "merge_overrides",
    "parse_bind",
    "read_config_file",
    "sim_config",
]
