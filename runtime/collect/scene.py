"""One scene of sim collection, the paper's procedure, through the runtime's own attempt executor.

Per scene (:meth:`SceneCollector.collect`):

1. Reset the world from the scene seed: random objects from the library at random stable poses on the table.
2. Connect a fresh set of simulated devices (gripper, wrist, taxels, depth camera) through the backend registry, exactly as a
   config file would, and prepare the gripper (activate, pinch mode, open) with :class:`policy.executor.AttemptExecutor`.
3. Render the depth frame (:meth:`AttemptExecutor.observe`) and the ground-truth task heat map of every task.
4. Plan grasp candidates on that frame with the planner (:mod:`perception.planner`).
5. Execute a mix of well and poorly scored candidates (``good_fraction`` of them from the best, the rest drawn from the
   worse half and executed off their planned pose by a seeded perturbation, see :class:`CollectConfig`), so the dataset
   holds positives and negatives. Each one runs the executor's steps in order (:meth:`AttemptExecutor.grasp_and_sense`:
   pre-grasp, goal wrist pose, close in pinch mode, read the taxels; the oracle takes its snapshot of the contacts;
   :meth:`AttemptExecutor.lift_and_judge`: lift 50 cm; collection always commits). After the hold, the one sim ground
   truth (:class:`hal.sim.ground_truth.SimGroundTruth`, the rule of docs/dataset.md) labels grasp success and task success
   for the scene's task and for every other task, from the parts the hand touched.
6. Between grasps the scene is restored by resetting the world from the same seed (a fresh PhysX scene: bit-identical).
   With ``teleport_to_pregrasp`` the wrist starts each attempt at its pre-grasp pose instead of travelling there from home
   through free space (the executor's move to the pre-grasp is then zero length); the travel time skipped is added to
   the real-time estimate of the summary (``realtime_s``).

Records depend on the scene task alone, never on what a process did before: the devices are new for every scene (the
camera's noise stream and frame counter start over), the world is rebuilt from the seed and the planner is seeded by it.
So a scene collected by any worker, local or on Ray, first or after a thousand others, gives the same records; the tests
check it.

An attempt that cannot be executed (the arm blocked on the approach, a goal outside the workspace, an exploding simulation)
is not a grasp: it is counted in the summary under its reason and the next candidate is tried, up to
``grasps_per_scene * max_tries_factor`` candidates.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from hal.errors import ConfigError, DeviceOperationError, DeviceTimeoutError, HalError, WorkspaceError
from hal.geometry import Pose, rot_y, rotation_angle
from hal.registry import create
from hal.sim.config import SimWorldConfig
from hal.sim.ground_truth import SimGroundTruth
from hal.sim.oracle import Oracle
from hal.sim.world import SimulationDivergedError, SimWorld
from hal.tasks import TASKS
from hal.types import DepthFrame
from perception.kinematics import APPROACH_AXIS_WRIST, CLOSING_AXIS_WRIST, GripperKinematics
from perception.planner import GraspCandidate, GraspPlanner, create_planner
from policy.dataset import Attempt, DatasetWriter, DuplicateSceneError, Labels, LabelSource, ObjectInfo, Observation
from policy.executor import AttemptExecutor, ExecutorConfig, HalBundle
from runtime.collect.config import CollectConfig

log = logging.getLogger(__name__)

CAPTURE_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class SceneTask:
    """What a worker needs to collect one scene: its index in the run, its id in the dataset and its random seed."""

    index: int
    scene_id: str
    seed: int


def scene_seed(run_seed: int, index: int) -> int:
    """The random seed of scene ``index`` of a run (31 bits; independent streams for neighbouring indices)."""
    state = np.random.SeedSequence([int(run_seed), int(index), 0xC011EC7]).generate_state(1, dtype=np.uint32)
    return int(state[0]) & 0x7FFFFFFF


def scene_id(run_seed: int, index: int) -> str:
    return f"seed{int(run_seed)}-s{int(index):06d}"


def scene_tasks(config: CollectConfig, indices: range | list[int] | None = None) -> list[SceneTask]:
    idx = range(config.scenes) if indices is None else indices
    return [SceneTask(index=int(i), scene_id=scene_id(config.seed, i), seed=scene_seed(config.seed, i)) for i in idx]


@dataclass
class SceneSummary:
    """What happened in one scene (JSON-safe; workers send it to the driver)."""

    scene_id: str
    index: int
    status: str  # "complete", "failed" (recorded as failed) or "duplicate" (already complete where it was written)
    task: str | None = None
    attempts: int = 0
    positives: int = 0
    negatives: int = 0
    task_successes: int = 0
    candidates: int = 0
    aborted: dict[str, int] = field(default_factory=dict)  # reason -> attempts that could not be executed
    sim_s: float = 0.0  # simulated seconds of everything the devices did (what a real-time simulator or robot would take)
    grasp_sim_s: float = 0.0  # of which the grasp attempts themselves (approach, close, sense, lift, hold)
    realtime_s: float = 0.0  # sim_s plus the free-space travel to each pre-grasp that was skipped: a real-time bound
    wall_s: float = 0.0
    cpu_s: float = 0.0  # CPU time of the collecting process (all its threads, the renderer's included) for the scene
    detail: str = ""
    worker: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class SceneOutcome:
    """A collected scene, ready to write: its observation and its labelled attempts (``observation_id`` filled on write)."""

    task: SceneTask
    observation: Observation
    attempts: list[Attempt]
    summary: SceneSummary


def pick_order(n: int, n_slots: int, good_fraction: float, rng: np.random.Generator) -> list[tuple[int, str]]:
    """Which candidates (ranks, best first) to try, in order, and whether each was picked as "good" or "poor".

    The better half of the ranks is the good pool, taken best first; the worse half, shuffled, is the poor pool. Slot ``i``
    is good when ``ceil((i + 1) * f) > ceil(i * f)`` (``f`` = good_fraction), so good and poor picks interleave in that
    proportion from the first slot on; a pool that runs out lends from the other."""
    n_good = math.ceil(n / 2)
    good = list(range(n_good))
    poor = [int(i) for i in rng.permutation(np.arange(n_good, n))]
    out: list[tuple[int, str]] = []
    for i in range(min(n, n_slots)):
        want_good = math.ceil((i + 1) * good_fraction) > math.ceil(i * good_fraction)
        if (want_good and good) or not poor:
            out.append((good.pop(0), "good"))
        else:
            out.append((poor.pop(0), "poor"))
    return out


class SceneCollector:
    """One simulator (world, planner, kinematics, oracle) that collects scene after scene. Not thread-safe."""

    def __init__(self, config: CollectConfig, *, executor_config: ExecutorConfig | None = None,
                 world_config: SimWorldConfig | None = None, name: str = "") -> None:
        self.config = config
        self.name = name
        self.executor_config = executor_config if executor_config is not None else ExecutorConfig()
        wc = world_config if world_config is not None else config.world_config()  # object source and regime
        if not wc.render:
            raise ConfigError("world_config.render", "collection renders depth: the world needs render=True")
        self.world = SimWorld(wc)
        self.kinematics = GripperKinematics(layout=self.world.layout)
        self.planner: GraspPlanner = create_planner({"type": config.planner})
        self.oracle = Oracle(self.world)
        # the one sim verdict (hal/sim/ground_truth.py): the same rule as the sim daemon's and the benchmarks'
        self.ground_truth = SimGroundTruth(self.world, None, self.oracle, hold_s=config.hold_s)
        self.warm_s: float | None = None

    def __str__(self) -> str:
        return f"SceneCollector({self.name or 'local'})"

    def reconfigure(self, config: CollectConfig) -> None:
        """Collect with ``config`` from now on. Its families, split and planner must be this simulator's (they shape the
        world and the planner it was built with); everything else may change."""
        built = ("families", "split", "planner", "regime", "objects_dir", "mix_library")
        diff = [k for k in built if getattr(config, k) != getattr(self.config, k)]
        if diff:
            raise ConfigError("collector", f"this simulator was built for other {diff}; make a new SceneCollector")
        self.config = config

    def close(self) -> None:
        self.world.close()

    # --- devices ---------------------------------------------------------------------------------------------------------

    def devices(self) -> HalBundle:
        """A fresh, connected set of sim devices on the world's current scene (built through the registry)."""
        made: list[Any] = []
        try:
            for cat in ("gripper", "arm", "tactile", "camera"):
                dev = create(cat, {"type": "sim"}, world=self.world)
                made.append(dev)
                dev.connect()
        except BaseException:
            for dev in reversed(made):
                dev.close()
            raise
        gripper, arm, tactile, camera = made
        return HalBundle(gripper=gripper, tactile=tactile, camera=camera, arm=arm)

    def warm_up(self) -> float:
        """Render once so that the process's shader compilation (seconds on a CPU renderer) is paid before any scene."""
        t0 = time.perf_counter()
        self.world.reset(0)
        hal = self.devices()
        try:
            hal.camera.capture(timeout_s=CAPTURE_TIMEOUT_S)
        finally:
            hal.close()
        self.warm_s = time.perf_counter() - t0
        log.info("%s: warmed up in %.1f s", self, self.warm_s)
        return self.warm_s

    # --- one scene -------------------------------------------------------------------------------------------------------

    def collect(self, task: SceneTask) -> SceneOutcome:
        """Collect one scene (see the module doc). Raises HalError when the scene cannot be built or observed."""
        cfg = self.config
        t_wall = time.perf_counter()
        world = self.world
        rng = np.random.default_rng([task.seed, 0x7A5C])
        world.reset(task.seed)
        supported = [t for t in cfg.tasks if any(o.spec.supports(t) for o in world.objects)]
        task_name = str(rng.choice(supported or list(cfg.tasks)))
        hal = self.devices()
        sim_s = 0.0
        aborted: Counter[str] = Counter()
        attempts: list[Attempt] = []
        grasp_sim_s = 0.0
        skipped_s = 0.0
        try:
            ex = AttemptExecutor(hal, kinematics=self.kinematics, config=self.executor_config)
            ex.prepare()
            frame = ex.observe(timeout_s=CAPTURE_TIMEOUT_S)
            camera: Any = hal.camera
            heatmaps = {t: camera.task_map(t) for t in TASKS} if cfg.heatmaps else {}
            objects = tuple(
                ObjectInfo(object_id=o.spec.name, family=o.spec.family, T_world_object=o.pose(),
                           meta={**o.spec.to_dict(), "index": o.index})
                for o in world.objects
            )
            camera.close()  # the grasps need no pictures; a closed camera adds nothing to the restored scenes
            candidates = self.planner.plan(frame, n_candidates=cfg.n_candidates, seed=task.seed)
            picks = pick_order(len(candidates), cfg.grasps_per_scene * cfg.max_tries_factor, cfg.good_fraction, rng)
            dirty = False
            for rank, pick in picks:
                if len(attempts) >= cfg.grasps_per_scene:
                    break
                if dirty:  # restore the scene as observed: rebuild it from the seed (the last object was lifted and dropped)
                    sim_s += world.time_s
                    world.reset(task.seed)
                    ex.prepare()
                dirty = True
                t_sim = world.time_s
                try:
                    goal, perturbation = self._goal(candidates[rank], pick, rng)
                    skipped_s += self._to_pregrasp(ex, goal)
                    attempts.append(self._attempt(ex, frame, candidates[rank], goal, perturbation, rank, pick, task_name,
                                                  len(candidates)))
                except SimulationDivergedError as exc:
                    aborted["diverged"] += 1
                    log.info("%s %s rank %d: simulation diverged: %s", self, task.scene_id, rank, exc)
                except DeviceTimeoutError as exc:
                    aborted["blocked"] += 1
                    log.debug("%s %s rank %d: %s", self, task.scene_id, rank, exc)
                except WorkspaceError as exc:
                    aborted["unreachable"] += 1
                    log.debug("%s %s rank %d: %s", self, task.scene_id, rank, exc)
                except DeviceOperationError as exc:
                    aborted["device_error"] += 1
                    log.info("%s %s rank %d: %s", self, task.scene_id, rank, exc)
                grasp_sim_s += world.time_s - t_sim
            sim_s += world.time_s
        finally:
            hal.close()
        observation = Observation(
            frame=frame, scene_id=task.scene_id, source="sim", heatmaps=heatmaps, objects=objects, seed=task.seed,
            meta={"task": task_name, "scene_index": task.index, "run_seed": cfg.seed, "families": list(cfg.families),
                  "split": cfg.split, "spawn": world.info.to_dict() if world.info is not None else {},
                  "planner": cfg.planner, "candidates": len(candidates)},
        )
        pos = sum(1 for a in attempts if a.labels.grasp_success)
        summary = SceneSummary(
            scene_id=task.scene_id, index=task.index, status="complete", task=task_name, attempts=len(attempts),
            positives=pos, negatives=len(attempts) - pos, task_successes=sum(1 for a in attempts if a.labels.task_success),
            candidates=len(candidates), aborted=dict(aborted), sim_s=round(sim_s, 4), grasp_sim_s=round(grasp_sim_s, 4),
            realtime_s=round(sim_s + skipped_s, 4),
            wall_s=time.perf_counter() - t_wall, worker=self.name,
        )
        return SceneOutcome(task=task, observation=observation, attempts=attempts, summary=summary)

    def _goal(self, cand: GraspCandidate, pick: str, rng: np.random.Generator) -> tuple[Pose, dict[str, float] | None]:
        """The wrist goal of a pick: the planned pose, or for a poor pick that pose perturbed (see CollectConfig)."""
        cfg = self.config
        if pick != "poor":
            return cand.T_world_wrist, None
        back = float(rng.uniform(*cfg.poor_backoff_m))
        shift = float(rng.uniform(-cfg.poor_shift_m, cfg.poor_shift_m))
        yaw = float(rng.uniform(-cfg.poor_yaw_rad, cfg.poor_yaw_rad))
        T = cand.T_world_wrist.copy()
        R = T[:3, :3]
        T[:3, 3] += shift * (R @ CLOSING_AXIS_WRIST) - back * (R @ APPROACH_AXIS_WRIST)
        T[:3, :3] = R @ rot_y(yaw)  # about the wrist's own approach axis (wrist y)
        return T, {"backoff_m": round(back, 5), "shift_m": round(shift, 5), "yaw_rad": round(yaw, 5)}

    def _to_pregrasp(self, ex: AttemptExecutor, goal: Pose) -> float:
        """Teleport the wrist to the executor's pre-grasp pose for ``goal``; returns the travel time that skipped."""
        if not self.config.teleport_to_pregrasp:
            return 0.0
        arm: Any = ex.hal.arm
        pre = ex.pregrasp_pose(goal)
        here = arm.wrist_pose()
        dist = float(np.linalg.norm(pre[:3, 3] - here[:3, 3]))
        turn = rotation_angle(here[:3, :3], pre[:3, :3])
        arm.teleport(pre)
        return max(dist / ex.config.approach_speed_m_s, turn / arm.config.angular_speed_rad_s)

    def _attempt(self, ex: AttemptExecutor, frame: DepthFrame, cand: GraspCandidate, goal: Pose,
                 perturbation: dict[str, float] | None, rank: int, pick: str, task_name: str, n_candidates: int) -> Attempt:
        """One executed, labelled grasp (raises the HAL's errors when it cannot be executed)."""
        cfg = self.config
        world = self.world
        gt = self.ground_truth
        gt.hold_s = cfg.hold_s  # reconfigure() may have changed it
        t0 = world.time_s
        # the executor's steps in order; collection always commits and lets the oracle see the closed grasp first
        timings: dict[str, float] = {}
        obs = ex.grasp_and_sense(frame, goal, timings)
        gt.closed()
        lift = ex.lift_and_judge(timings)
        verdict = gt.verdict(task=task_name, lifted=True, lift_m=ex.config.lift_height_m)
        lift_m = ex.config.lift_height_m
        labels = Labels(grasp_success=verdict.success, source=LabelSource.SIM_ORACLE, task=task_name,
                        task_success=verdict.task_success, task_success_all=verdict.task_success_all)
        target = None if verdict.object_index is None else world.objects[verdict.object_index]
        meta: dict[str, Any] = {
            "rank": rank, "pick": pick, "perturbation": perturbation, "candidate_score": round(cand.score, 6),
            "candidates": n_candidates, "planner": cand.planner, "width_m": round(float(cand.width_m), 5),
            "quality": {k: round(v, 5) for k, v in cand.quality.items()},
            "object_index": verdict.object_index, "object_id": None if target is None else target.spec.name,
            "grasped_by_two_fingers": verdict.grasped_by_two_fingers, "hand_contacts": verdict.hand_contacts,
            "contact_parts": list(verdict.contact_parts),
            "held_by_gripper": lift.held, "object_detected_after_lift": bool(lift.gripper.object_detected),
            "taxels_in_contact_after_lift": int(lift.tactile.contact.sum()),
            "approach_blocked_m": timings.get("approach_blocked_m"),
            "sim_s": round(world.time_s - t0, 4), "lift_m": lift_m, "hold_s": cfg.hold_s,
        }
        return Attempt(
            observation_id=-1, T_world_wrist=obs.T_world_wrist_goal, command=obs.command, status_before=obs.gripper_before,
            status_after=obs.gripper_after, tactile=obs.tactile, joint_positions_rad=obs.joint_angles,
            joint_names=tuple(self.kinematics.joint_names), T_world_wrist_actual=obs.T_world_wrist,
            planner_score=cand.score if perturbation is None else None,
            labels=labels, meta=meta,
        )


def write_scene(writer: DatasetWriter, outcome: SceneOutcome) -> SceneSummary:
    """Write a collected scene atomically (observation, attempts and the complete scene row commit together).

    A scene that is already complete in ``writer``'s dataset is left as it is and reported as ``"duplicate"``."""
    task = outcome.task
    try:
        with writer.scene(task.scene_id, seed=task.seed):
            oid = writer.add_observation(outcome.observation)
            for a in outcome.attempts:
                writer.add_attempt(replace(a, observation_id=oid))
    except DuplicateSceneError:
        return replace(outcome.summary, status="duplicate", detail="already complete in this dataset")
    return outcome.summary


def failed_summary(task: SceneTask, detail: str, *, worker: str = "", wall_s: float = 0.0) -> SceneSummary:
    return SceneSummary(scene_id=task.scene_id, index=task.index, status="failed", detail=detail, worker=worker, wall_s=wall_s)


def collect_and_write(collector: SceneCollector, writer: DatasetWriter, task: SceneTask) -> SceneSummary:
    """Collect ``task`` and write it; a scene that raises a HAL error is recorded as failed (it would fail again the same
    way: the procedure is deterministic), with the error as its detail."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    if writer.scene_status(task.scene_id) == "complete":
        return SceneSummary(scene_id=task.scene_id, index=task.index, status="duplicate", detail="already complete",
                            worker=collector.name)
    try:
        outcome = collector.collect(task)
    except (HalError, ConfigError) as exc:
        detail = f"{type(exc).__name__}: {exc}"
        log.warning("%s: scene %s failed: %s", collector, task.scene_id, detail)
        writer.mark_scene_failed(task.scene_id, detail, seed=task.seed)
        return failed_summary(task, detail, worker=collector.name, wall_s=time.perf_counter() - t0)
    summary = write_scene(writer, outcome)
    summary.wall_s = time.perf_counter() - t0
    summary.cpu_s = time.process_time() - c0
    return summary


__all__ = ["SceneCollector", "SceneOutcome", "SceneSummary", "SceneTask", "collect_and_write", "failed_summary", "pick_order",
           "scene_id", "scene_seed", "scene_tasks", "write_scene"]
