"""Grasp candidate planners: a depth frame in, wrist poses ``T_world_wrist`` with scores out, best first.

The interface is :class:`GraspPlanner` (``plan(frame, *, n_candidates, seed, task_map=None)``, deterministic for a seed).
Planners are chosen by a ``type`` string in config (:func:`create_planner`), from :data:`PLANNERS` or as
``"package.module:Class"``, so GPD, GQ-CNN or a user's own planner can be plugged in without touching the callers (the sim
collection and the daemon).

Shipped planners, each in its own module:

- ``pinch`` (:mod:`perception.pinch`, the default): the 3-Finger pinch on the height map *and* on the point cloud with its
  normals (bowl rims with a finger inside, handles, caps and lids, lying tools), top-down and tilted, drawn first from the
  task-compatible pixels when a task map is given.
- ``antipodal`` (:mod:`perception.antipodal`): the 2.5D height-map pinch planner it grew from (kept, unchanged).

Wrist frame (the URDF's ``palm``): approach = wrist +y, closing axis = wrist x (from B/C toward A), z = x cross y. The world is
z-up with a horizontal table (the simulator's and the robot base's convention).

After each ``plan()`` a planner exposes ``last_rejections``: how many sampled grasps each test threw away (``width``,
``friction``, ``collision``, ``table``, ``reach``, ...), so a caller can say why fewer candidates than asked came back.
"""

from __future__ import annotations

import abc
import dataclasses
import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hal.config import check_int, check_positive, config_from_dict
from hal.errors import ConfigError
from hal.geometry import Pose, as_pose
from hal.types import DepthFrame

if TYPE_CHECKING:  # loaded lazily at run time (see __getattr__ at the end): these modules import this one
    from perception.antipodal import AntipodalPlanner, AntipodalPlannerConfig, SceneModel
    from perception.pinch import PinchPlanner, PinchPlannerConfig

Vec3 = NDArray[np.float64]


def _vec3(name: str, v: Any) -> Vec3:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ConfigError(name, f"must be 3 finite numbers, got {v!r}")
    return a


@dataclass(frozen=True, kw_only=True, eq=False)
class GraspCandidate:
    """One planned grasp, in the world frame (metres).

    ``T_world_wrist`` is the goal wrist pose; ``score`` in [0, 1], higher is better; ``width_m`` the object's width between
    the two contacts; ``contact_a_world`` where finger A should touch, ``contact_bc_world`` the midpoint of where fingers B and
    C should touch; ``approach_world`` (= wrist +y) and ``closing_axis_world`` (= wrist x, from B/C toward A) unit vectors.
    """

    T_world_wrist: Pose
    score: float
    width_m: float
    contact_a_world: Vec3
    contact_bc_world: Vec3
    approach_world: Vec3
    closing_axis_world: Vec3
    grasp_center_world: Vec3 | None = None  # midpoint of the contacts (default: computed)
    finger_count: float | None = None  # count at which the free fingers would touch this width (planning estimate)
    quality: Mapping[str, float] = field(default_factory=dict)  # the score's components, each in [0, 1]
    planner: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_world_wrist", as_pose(self.T_world_wrist, name="T_world_wrist"))
        if not (isinstance(self.score, (int, float)) and 0.0 <= float(self.score) <= 1.0):
            raise ConfigError("score", f"must be a number in [0, 1], got {self.score!r}")
        object.__setattr__(self, "score", float(self.score))
        check_positive("width_m", self.width_m, allow_zero=True)
        for name in ("contact_a_world", "contact_bc_world", "approach_world", "closing_axis_world"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        center = 0.5 * (self.contact_a_world + self.contact_bc_world) if self.grasp_center_world is None else self.grasp_center_world
        object.__setattr__(self, "grasp_center_world", _vec3("grasp_center_world", center))
        object.__setattr__(self, "quality", {str(k): float(v) for k, v in dict(self.quality).items()})

    def to_dict(self) -> dict[str, Any]:
        return {
            "T_world_wrist": self.T_world_wrist.tolist(),
            "score": self.score,
            "width_m": float(self.width_m),
            "contact_a_world": self.contact_a_world.tolist(),
            "contact_bc_world": self.contact_bc_world.tolist(),
            "approach_world": self.approach_world.tolist(),
            "closing_axis_world": self.closing_axis_world.tolist(),
            "grasp_center_world": None if self.grasp_center_world is None else self.grasp_center_world.tolist(),
            "finger_count": self.finger_count,
            "quality": dict(self.quality),
            "planner": self.planner,
        }

    @classmethod
    def _trusted(cls, **values: Any) -> GraspCandidate:
        """Build without re-validating (for a planner's own, already consistent arrays: as_pose's checks cost ~0.1 ms each)."""
        obj = object.__new__(cls)
        for f in dataclasses.fields(cls):
            v = values.get(f.name, f.default if f.default is not dataclasses.MISSING else None)
            if f.name == "quality":
                v = {str(k): float(x) for k, x in dict(values.get("quality", {})).items()}
            object.__setattr__(obj, f.name, v)
        return obj

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GraspCandidate:
        try:
            return cls(
                T_world_wrist=np.asarray(d["T_world_wrist"], dtype=np.float64), score=float(d["score"]), width_m=float(d["width_m"]),
                contact_a_world=np.asarray(d["contact_a_world"]), contact_bc_world=np.asarray(d["contact_bc_world"]),
                approach_world=np.asarray(d["approach_world"]), closing_axis_world=np.asarray(d["closing_axis_world"]),
                grasp_center_world=None if d.get("grasp_center_world") is None else np.asarray(d["grasp_center_world"]),
                finger_count=None if d.get("finger_count") is None else float(d["finger_count"]),
                quality=dict(d.get("quality", {})), planner=str(d.get("planner", "")),
            )
        except KeyError as exc:
            raise ConfigError("grasp_candidate", f"missing field {exc}") from exc


class GraspPlanner(abc.ABC):
    """A vision-based grasp planner: a depth frame in, grasp candidates (wrist poses with scores) out.

    Subclasses set ``config_class`` (a validated keyword-only config dataclass) and take ``(config)`` in ``__init__``, so
    :func:`create_planner` can build them from a plain dict.
    """

    config_class: ClassVar[type[Any]]
    name: ClassVar[str] = ""

    def __init__(self, config: Any) -> None:
        self.config = config
        # why the last plan() returned what it did: test name -> sampled grasps it rejected (empty before the first plan)
        self.last_rejections: dict[str, int] = {}

    @abc.abstractmethod
    def plan(self, frame: DepthFrame, *, n_candidates: int, seed: int,
             task_map: NDArray[np.floating[Any]] | None = None) -> list[GraspCandidate]:
        """Up to ``n_candidates`` grasps for ``frame``, best first (highest score); the same list for the same frame, seed
        and task map. Fewer (possibly none) when the scene does not offer that many valid grasps; ``last_rejections`` then
        says which tests rejected the rest. A frame without a valid depth pixel, or with a K that is not 3x3, raises the
        encoder's input errors (PerceptionInputError / ConfigError).

        ``task_map``: optional (H, W) per-pixel task compatibility in [0, 1] on the frame's pixels; a planner that supports
        it draws contacts from the compatible regions first (the ranking blend stays with the caller). None: task-blind.
        Planners that do not use it accept and ignore it."""


def check_n_candidates(n_candidates: Any) -> int:
    """The one validation of ``n_candidates`` every planner shares."""
    check_int("n_candidates", n_candidates, low=0)
    return int(n_candidates)


def check_task_map(task_map: Any, frame: DepthFrame) -> NDArray[np.float32] | None:
    """``task_map`` as (H, W) float32 in [0, 1] matching ``frame``'s depth image, or None; a clear error otherwise."""
    if task_map is None:
        return None
    tm = np.asarray(task_map, dtype=np.float32)
    shape = np.asarray(frame.depth_m).shape
    if tm.shape != shape:
        raise ConfigError("task_map", f"must have the depth image's shape {shape}, got {tm.shape}",
                          hint="pass the map rendered or predicted for this very frame")
    if not np.all(np.isfinite(tm)) or float(tm.min(initial=0.0)) < 0.0 or float(tm.max(initial=0.0)) > 1.0:
        raise ConfigError("task_map", "values must be finite and in [0, 1]")
    return tm


# ---------------------------------------------------------------------------------------------------------------- registry

PLANNERS: dict[str, str] = {
    "antipodal": "perception.antipodal:AntipodalPlanner",
    "pinch": "perception.pinch:PinchPlanner",
}
DEFAULT_PLANNER = "pinch"  # the type the configs (collection, daemon) choose when none is given


def register_planner(type_name: str, target: str) -> None:
    """Add a planner under ``type_name``; ``target`` is ``"module:Class"``."""
    if ":" not in target:
        raise ConfigError("planner.type", f"target must be 'module:Class', got {target!r}")
    PLANNERS[type_name] = target


def resolve_planner(type_name: str) -> type[GraspPlanner]:
    """The planner class for a registered type string or a ``"module:Class"`` path."""
    target = PLANNERS.get(type_name, type_name if ":" in type_name else None)
    if target is None:
        raise ConfigError("planner.type", f"unknown planner {type_name!r}; known: {sorted(PLANNERS)} or 'module:Class'")
    module_name, _, class_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError("planner.type", f"planner module {module_name!r} cannot be imported: {exc}") from exc
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, GraspPlanner)):
        raise ConfigError("planner.type", f"{target!r} is not a GraspPlanner subclass")
    return cls


def create_planner(config: Mapping[str, Any]) -> GraspPlanner:
    """Build the planner ``config`` describes: ``config['type']`` picks the class, the other keys are its config."""
    if "type" not in config:
        raise ConfigError("planner.type", "is required", hint=f"one of {sorted(PLANNERS)} or 'module:Class'")
    fields = dict(config)
    cls = resolve_planner(str(fields.pop("type")))
    cfg = config_from_dict(cls.config_class, fields, path="planner")
    return cls(cfg)


def candidates_to_dicts(candidates: list[GraspCandidate]) -> list[dict[str, Any]]:
    return [c.to_dict() for c in candidates]


# The planners' own names stay importable from here (``from perception.planner import AntipodalPlanner``), loaded on first
# use: their modules import this one, so importing them at the top would be circular.
_LAZY = {
    "AntipodalPlanner": "perception.antipodal", "AntipodalPlannerConfig": "perception.antipodal", "SceneModel": "perception.antipodal",
    "PinchPlanner": "perception.pinch", "PinchPlannerConfig": "perception.pinch",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "DEFAULT_PLANNER", "PLANNERS", "AntipodalPlanner", "AntipodalPlannerConfig", "GraspCandidate", "GraspPlanner",
    "PinchPlanner", "PinchPlannerConfig", "SceneModel", "candidates_to_dicts", "check_n_candidates", "check_task_map",
    "create_planner", "register_planner", "resolve_planner",
]
