"""Configs of a collection run: what each scene does (:class:`CollectConfig`) and how the scenes are run (:class:`PoolConfig`,
:class:`RayConfig`). Keyword-only, validated, units in the field names.

Only :class:`CollectConfig` decides what is recorded: it is stored in ``<out>/collect.json`` and ``--resume`` refuses to
continue a dataset with a different one (the same scene id would otherwise mean two different scenes). ``scenes`` is the
exception: a resumed run may ask for more scenes than the first one did.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hal.config import check_choice, check_int, check_positive, check_range, config_from_dict
from hal.errors import ConfigError
from hal.sim.config import FAMILIES, SimWorldConfig
from hal.sim.regime import REGIME_NAMES
from hal.tasks import TASKS

CONFIG_FILE = "collect.json"  # beside dataset.sqlite: the CollectConfig every scene of this dataset was collected with
# fields of CollectConfig that may differ between a run and the run that resumes it (they do not change any scene's records)
RESUMABLE_FIELDS = ("scenes",)


@dataclass(frozen=True, kw_only=True)
class CollectConfig:
    """The paper's per-scene procedure: spawn objects, render, plan, execute a mix of good and poor grasps, label."""

    scenes: int  # scene indices 0 .. scenes-1 are collected (scene ids and seeds follow from `seed` and the index)
    grasps_per_scene: int = 4  # labelled grasps executed per scene (fewer when the planner finds fewer candidates)
    seed: int = 0  # run seed: scene k's random seed is derived from (seed, k), so runs with the same seed are identical
    families: tuple[str, ...] = FAMILIES  # object families scenes draw from (the world's object library)
    split: str = "train"  # the object library split (held-out shapes only in "test")
    tasks: tuple[str, ...] = TASKS  # each scene's task is drawn from these (among the ones its objects support)
    n_candidates: int = 24  # grasp candidates asked from the planner per scene; the executed grasps are picked from them
    good_fraction: float = 0.5  # share of a scene's grasps taken from the best-scored candidates; the rest from the worse half
    # "poor" picks are executed off their planned pose: the simulated pinch is forgiving (the planner's worst candidates held
    # 24 of 27 times when tried as planned), so without this a dataset would hold almost no failures. Backing off along the
    # approach (a shallower pinch) is what makes grasps fail: 3 cm failed about half the time, 5 cm nearly always.
    poor_backoff_m: tuple[float, float] = (0.02, 0.05)  # uniform back-off along -approach
    poor_shift_m: float = 0.02  # uniform shift along the closing axis, either way
    poor_yaw_rad: float = 0.3  # uniform turn about the approach axis, either way
    teleport_to_pregrasp: bool = True  # start each attempt at its pre-grasp pose (free-space travel from home is not simulated)
    hold_s: float = 0.5  # after the 50 cm lift the object is held this long (simulated) before the oracle judges the grasp
    max_tries_factor: int = 2  # at most grasps_per_scene * this candidates are tried (an attempt aborts when the arm is blocked)
    heatmaps: bool = True  # render and store the ground-truth task heat map of every task with the depth frame
    planner: str = "pinch"  # perception.planner type string (the candidates' source; "antipodal": the height-map planner)
    # hal.sim.regime: "nominal" (the simulator as before) or "realistic" (randomized mass, centre of mass, friction, hand-eye,
    # depth, finger force and speed; docs/regime.md); collect.json of datasets from before regimes existed read as nominal
    regime: str = "nominal"
    # a lab's own object files (hal.sim.mesh_objects, docs/objects.md): scenes draw from them, `split` choosing train or test
    # files (a file is never in both); the absolute path is stored in collect.json, so a resume draws from the same folder
    objects_dir: str | None = None
    mix_library: bool = False  # with objects_dir: each draw picks the folder or the procedural library (families) at even odds

    def __post_init__(self) -> None:
        check_int("scenes", self.scenes, low=0)
        check_int("grasps_per_scene", self.grasps_per_scene, low=1, high=64)
        check_int("seed", self.seed, low=0, high=2**31 - 1)
        if not isinstance(self.families, tuple) or not self.families:
            raise ConfigError("families", f"must be a non-empty tuple of families, got {self.families!r}")
        for f in self.families:
            check_choice("families", f, FAMILIES)
        if len(set(self.families)) != len(self.families):
            raise ConfigError("families", f"lists a family twice: {self.families!r}")
        check_choice("split", self.split, ("train", "test", "all"))
        if not isinstance(self.tasks, tuple) or not self.tasks:
            raise ConfigError("tasks", f"must be a non-empty tuple of tasks, got {self.tasks!r}")
        for t in self.tasks:
            check_choice("tasks", t, TASKS)
        check_int("n_candidates", self.n_candidates, low=1, high=1000)
        check_range("good_fraction", self.good_fraction, 0.0, 1.0)
        check_positive("hold_s", self.hold_s, allow_zero=True)
        if (not isinstance(self.poor_backoff_m, tuple) or len(self.poor_backoff_m) != 2
                or not 0.0 <= self.poor_backoff_m[0] <= self.poor_backoff_m[1] <= 0.2):
            raise ConfigError("poor_backoff_m", f"must be (low, high) with 0 <= low <= high <= 0.2, got {self.poor_backoff_m!r}")
        check_range("poor_shift_m", self.poor_shift_m, 0.0, 0.1)
        check_range("poor_yaw_rad", self.poor_yaw_rad, 0.0, math.pi)
        if not isinstance(self.teleport_to_pregrasp, bool):
            raise ConfigError("teleport_to_pregrasp", f"must be a bool, got {self.teleport_to_pregrasp!r}")
        check_int("max_tries_factor", self.max_tries_factor, low=1, high=10)
        if not isinstance(self.heatmaps, bool):
            raise ConfigError("heatmaps", f"must be a bool, got {self.heatmaps!r}")
        if not isinstance(self.planner, str) or not self.planner:
            raise ConfigError("planner", "must name a planner type")
        check_choice("regime", self.regime, REGIME_NAMES)
        if self.objects_dir is not None and (not isinstance(self.objects_dir, str) or not self.objects_dir):
            raise ConfigError("objects_dir", f"must be a folder path or None, got {self.objects_dir!r}")
        if not isinstance(self.mix_library, bool):
            raise ConfigError("mix_library", f"must be a bool, got {self.mix_library!r}")
        if self.mix_library and self.objects_dir is None:
            raise ConfigError("mix_library", "mixes file objects into the library's: it needs objects_dir")

    def world_config(self) -> SimWorldConfig:
        """The simulated world these scenes are drawn in (its object source and regime)."""
        return SimWorldConfig(families=self.families, split=self.split, regime=self.regime, objects_dir=self.objects_dir,
                              mix_library=self.mix_library)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CollectConfig:
        return config_from_dict(cls, d, path="collect")

    def differences(self, other: CollectConfig) -> dict[str, tuple[Any, Any]]:
        """Fields that differ from ``other`` and would change the records (``scenes`` is not one of them)."""
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if k not in RESUMABLE_FIELDS and a[k] != b[k]}


@dataclass(frozen=True, kw_only=True)
class PoolConfig:
    """Local worker processes: each keeps one simulator (and its compiled shaders) for all the scenes it is given."""

    workers: int = 2  # worker processes; 0 runs the scenes in the calling process (no crash or hang detection)
    scene_timeout_s: float = 120.0  # wall time a worker may spend on one scene before it counts as hung and is killed
    startup_timeout_s: float = 600.0  # wall time a worker may take to start (imports, first render compiles the shaders)
    max_retries: int = 1  # a scene whose worker crashed or hung is retried this many times, then recorded as failed
    stop_grace_s: float = 60.0  # on Ctrl-C, in-flight scenes may finish for this long (a second Ctrl-C stops at once)
    poll_interval_s: float = 0.25  # how often the driver wakes without news (progress, deadlines)
    keep_shards: bool = False  # keep the workers' shards after they were merged (they are deleted otherwise)

    def __post_init__(self) -> None:
        check_int("workers", self.workers, low=0, high=512)
        for name in ("scene_timeout_s", "startup_timeout_s", "poll_interval_s"):
            check_positive(name, getattr(self, name))
        check_positive("stop_grace_s", self.stop_grace_s, allow_zero=True)
        check_int("max_retries", self.max_retries, low=0, high=10)
        if not isinstance(self.keep_shards, bool):
            raise ConfigError("keep_shards", f"must be a bool, got {self.keep_shards!r}")


@dataclass(frozen=True, kw_only=True)
class RayConfig:
    """The same scenes as Ray tasks on an existing Ray cluster (``address``: "auto", "ray://host:10001", "host:6379")."""

    address: str = "auto"  # passed to ray.init(address=...); ignored when Ray is already initialised in this process
    scenes_per_task: int = 4  # scenes per Ray task: one shard per task (amortises the shard's creation and its merge)
    cpus_per_task: float = 1.0  # Ray resource request of a task (the simulator is single-threaded; rendering uses more)
    max_in_flight: int | None = None  # tasks submitted at once; None: the cluster's CPUs / cpus_per_task
    task_timeout_s: float | None = None  # None: scene_timeout_s of the pool config times scenes_per_task, plus its startup

    def __post_init__(self) -> None:
        if not isinstance(self.address, str) or not self.address:
            raise ConfigError("address", "must name a Ray cluster ('auto' for the local node's)")
        check_int("scenes_per_task", self.scenes_per_task, low=1, high=1000)
        check_positive("cpus_per_task", self.cpus_per_task)
        if self.max_in_flight is not None:
            check_int("max_in_flight", self.max_in_flight, low=1)
        if self.task_timeout_s is not None and not (isinstance(self.task_timeout_s, (int, float)) and math.isfinite(self.task_timeout_s)
                                                    and self.task_timeout_s > 0):
            raise ConfigError("task_timeout_s", f"must be a positive number of seconds or None, got {self.task_timeout_s!r}")


__all__ = ["CONFIG_FILE", "CollectConfig", "PoolConfig", "RayConfig"]
