"""Runtime benchmark: touch-verified grasp selection vs the top vision candidate, in closed loop in simulation, on the same
held-out seeded scenes in the same run; decision latency; status-endpoint latency under load during grasps.

    .venv/bin/python benchmarks/bench_runtime.py [--trials 100] [--seed-base 50000] [--model MODEL.onnx | --train-from DATASET]
                                                [--collect-scenes 60] [--status-grasps 4] [--planner pinch]

1. The model: ``--model`` (default: the shipped models/vtgrasp-default.onnx when it exists); else one trained here on
   ``--train-from`` (a dataset of ``vtgrasp collect``); else one trained here on ``--collect-scenes`` scenes collected now
   (``runtime.collect``, train split: objects never used by the trials). Training needs torch (the training extra).
2. Trials: held-out scenes (split "test": held-out object shapes), cluttered (3 to 5 objects), D435 depth noise. On each
   scene, first the vision baseline (commit the top-ranked candidate), then touch-verified selection (close, sense, score;
   commit when the model says so, else release and try the next, up to ``--max-attempts``). Both rank candidates the same
   way, from the same planner seed. The score is the oracle's verdict on the first committed lift; a scene where nothing
   is committed counts as a failure. Scenes where the simulation diverged in either run are left out of both.
3. Decision latency: the tactile frame read -> decision returned (kinematics, encoder, ONNX inference) of every closed
   grasp of the touch runs.
4. Status latency: the daemon (HTTP API, uvicorn, in this process) runs ``--status-grasps`` grasps while a client thread
   sends GET /status at 100 requests/s; the latency of each request as the client sees it.

Task success (sim oracle: held *and* gripped only on task-compatible parts, ``SelectionResult.task_success``) per strategy:
scene i asks task ``TASKS[i % 4]``; a scene makes its task possible when one of its objects has a part compatible with it
(:meth:`hal.sim.objects.ObjectSpec.supports`): the task rates are over those scenes, overall and per task. The part labels
say nothing of the hand (a bottle's cap is labelled ``open`` and passes between B and C): with ``--oracle-trials K`` the pinch
oracle (:meth:`hal.sim.grasp_oracle.GraspOracle.evaluate` with ``task``) first tries up to K pinches on the compatible parts
of each trial scene, and the JSON adds task_oracle_possible_scenes (+ _by_task) and task_success_rate_<strategy>_oracle_possible
(+ _by_task): the rates over the scenes where one of those pinches did the task.

``--objects-dir DIR`` (docs/objects.md): the trials and the status daemon draw their objects from a lab's URDF / mesh files
(every file of the folder: the model was not trained on any), and the JSON line adds objects_dir, objects_loaded and
objects_rejected (file and reason: degenerate meshes, objects too large or too small for the pinch).

Prints a comparison, then ends with one JSON line: touch_success_rate, vision_success_rate, trials, decision_ms_p50,
decision_ms_p99, status_ms_p50, status_ms_p99, task_success_rate_vision, task_success_rate_touch, task_possible_scenes and
their per-task dicts (…_by_task) (and more); with ``--ranker-model`` also vision_learned_success_rate (the top candidate
of a depth-only network's ranking, committed without touch: the GQ-CNN-style baseline), touch_learned_success_rate (touch
verification on that ranking) and their task success.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("bench_runtime")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hal.tasks import TASKS  # noqa: E402
from runtime.daemon.config import DEFAULT_MODEL_PATH  # noqa: E402


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs, dtype=np.float64), q)) if xs else float("nan")


# ------------------------------------------------------------------------------------------------------------------ model


def train_model(dataset: Path, out: Path, *, epochs: int, seed: int, encoder: dict[str, Any]) -> Path:
    """Train the grasp-success CNN on ``dataset`` with the encoder config ``encoder`` (split by object) and export it."""
    from perception.encoder import EncoderConfig
    from policy.inputs import load_training_data
    from policy.training.export import export_checkpoint
    from policy.training.train import TrainConfig
    from policy.training.train import train_model as train

    t0 = time.perf_counter()
    data = load_training_data(dataset, EncoderConfig.from_dict(encoder), group_by="object")
    print(f"training on {len(data)} attempts ({int(data.y.sum())} positive) from {dataset}, encoder {encoder}", flush=True)
    run = out / "run"
    result = train(data, config=TrainConfig(max_epochs=epochs, seed=seed), out_dir=run)
    print(f"  test metrics: {getattr(result, 'test_metrics', None)}", flush=True)
    path = out / "bench-model.onnx"
    export_checkpoint(run, path)
    print(f"trained and exported {path} in {time.perf_counter() - t0:.0f} s", flush=True)
    return path


def collect(out: Path, scenes: int, seed: int) -> Path:
    from runtime.collect import CollectConfig, PoolConfig
    from runtime.collect.driver import run_collection

    t0 = time.perf_counter()
    report = run_collection(out, CollectConfig(scenes=scenes, seed=seed, split="train"), pool=PoolConfig(workers=0),
                            handle_sigint=False)
    print(f"collected {scenes} training scenes in {time.perf_counter() - t0:.0f} s: {report}", flush=True)
    return out


# ------------------------------------------------------------------------------------------------------------------ trials


def run_counting_device_errors(selector: Any, task: str, seed: int, errors: list[str]) -> Any:
    """``selector.run(task, seed=seed)``; a device error (a simulated arm blocked beyond its tolerance, say) is that run's
    failure, as the daemon reports it (outcome "error"), not the end of the benchmark: it is appended to ``errors``."""
    from hal.errors import HalError
    from policy.selection import SelectionResult

    try:
        return selector.run(task, seed=seed)
    except HalError as exc:
        log.warning("seed %d, task %s: device error, counted as a failed run: %s", seed, task, exc)
        errors.append(f"seed {seed} {task}: {exc}")
        return SelectionResult(task=task, strategy=selector.config.strategy, outcome="error", reason=str(exc))


class TrialRig:
    """One simulated world for all trials; every run gets fresh devices (gripper, taxels, camera, arm), as the collection
    does, so the vision and the touch run of a scene start from the same state and see the same frame, the same candidates
    and the same ranking: they can only differ where the model's decision differs (or where the physics is chaotic)."""

    def __init__(self, n_objects: tuple[int, int], *, extrinsics_error_m: float = 0.0, extrinsics_error_rad: float = 0.0,
                 planner: str = "pinch", regime: str = "nominal", objects_dir: str | None = None,
                 planner_options: dict[str, Any] | None = None) -> None:
        from hal.sim.config import SimWorldConfig
        from hal.sim.oracle import Oracle
        from hal.sim.world import SimWorld
        from perception.planner import create_planner

        # objects_dir (docs/objects.md): every file of the folder, none of which the model was trained on
        self.world = SimWorld(SimWorldConfig(split="test", n_objects=n_objects, regime=regime,  # hal.sim.regime
                                             objects_dir=objects_dir, objects_split=None if objects_dir is None else "all"))
        self.oracle = Oracle(self.world)
        self.planner = create_planner({"type": planner, **(planner_options or {})})
        self.extrinsics_error_m = extrinsics_error_m
        self.extrinsics_error_rad = extrinsics_error_rad
        self.device_errors: list[str] = []  # one entry per run ended by a device error (reported as device_error_runs)
        self._oracle_geometry: Any = None  # the pinch oracle's gripper model, built on first use (task_oracle)

    def believed_pose(self, T_world_camera: Any, seed: int) -> Any:
        """The camera pose the robot believes (hand-eye calibration error): the true pose moved by a fixed distance and
        turned by a fixed angle, in directions drawn from the scene seed."""
        from hal.geometry import make_pose

        rng = np.random.default_rng([seed, 0xCA11B])
        d = rng.normal(size=3)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        a = self.extrinsics_error_rad
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
        return np.asarray(T_world_camera) @ make_pose(R, self.extrinsics_error_m * d / np.linalg.norm(d))

    def run(self, seed: int, task: str, selection: dict[str, Any], scorer: Any, ranker: Any = None, *,
            task_maps: Any = "ground_truth", planner: Any = None) -> Any:
        """One request on scene ``seed`` with fresh devices: its SelectionResult. ``task_maps``: ``"ground_truth"`` (the
        simulator's maps), None (task-blind) or a task-map source; ``planner``: another planner than the rig's."""
        from policy.executor import AttemptExecutor, HalBundle
        from policy.selection import GraspSelector, SelectionConfig, SimGroundTruth

        self.world.reset(seed)
        devices = self.devices()
        try:
            camera = devices["camera"]
            seen = camera
            if self.extrinsics_error_m > 0 or self.extrinsics_error_rad > 0:
                from runtime.daemon.devices import CalibratedCamera

                seen = CalibratedCamera(camera, T_world_camera=self.believed_pose(camera.T_world_camera, seed))
            gt = SimGroundTruth(self.world, camera, self.oracle)
            executor = AttemptExecutor(HalBundle(devices["gripper"], devices["tactile"], seen, devices["arm"]))
            sel = GraspSelector(executor, self.planner if planner is None else planner, scorer, SelectionConfig(**selection),
                                task_maps=gt if task_maps == "ground_truth" else task_maps, ground_truth=gt, ranker=ranker)
            return run_counting_device_errors(sel, task, seed, self.device_errors)
        finally:
            for d in devices.values():
                d.close()

    def devices(self) -> dict[str, Any]:
        """Fresh simulated devices on the world as it is now (gripper, tactile, camera, arm), connected."""
        from hal.registry import create

        devices = {c: create(c, {"type": "sim"}, world=self.world) for c in ("gripper", "tactile", "camera", "arm")}
        for d in devices.values():
            d.connect()
        return devices

    def task_possible(self, task: str) -> bool:
        """The scene now loaded has an object with a part compatible with ``task``."""
        return any(o.spec.supports(task) for o in self.world.objects)

    def task_oracle(self, seed: int, task: str, trials: int) -> dict[str, Any]:
        """Whether ``task`` can succeed on scene ``seed`` with this hand: the pinch oracle (hal.sim.grasp_oracle) on the
        true shapes tries up to ``trials`` pinches with both contacts on compatible parts, in physics, on this rig's own
        world (its hand connected only meanwhile); a scene where no object has a compatible part is not tried.
        ``{"possible", "pairs", "trials", "invalid"}``: possible is a lower bound (a diverged simulation: False, with
        ``invalid`` saying why). Every run after it starts from the seed again, as every run does."""
        from hal.sim.grasp_oracle import GraspOracle, GraspOracleConfig
        from hal.sim.trial import SimRig
        from perception.gripper_model import oracle_geometry

        self.world.reset(seed)  # the scene task_possible reads, and the one the oracle's devices bind to
        if not self.task_possible(task):
            return {"possible": False, "pairs": 0, "trials": 0, "invalid": None}
        if self._oracle_geometry is None:
            self._oracle_geometry = oracle_geometry()
        rig = SimRig(world=self.world, camera=False).connect()
        try:
            verdict = GraspOracle(rig, self._oracle_geometry, GraspOracleConfig(max_trials=trials)).evaluate(seed, task=task)
        finally:
            rig.close()
        return {"possible": bool(verdict.invalid is None and verdict.task_holdable[task]), "pairs": verdict.pairs,
                "trials": len(verdict.trials), "invalid": verdict.invalid}

    def close(self) -> None:
        self.world.close()


def run_trials(trig: TrialRig, scorer: Any, seeds: list[int], thresholds: list[float], max_attempts: int,
               label: str, on_exhausted: str = "best", touch_retry: bool = False, ranker: Any = None,
               oracle_trials: int = 0) -> dict[str, Any]:
    """Per scene (with ``oracle_trials``, first whether the pinch oracle can do the task there, TrialRig.task_oracle): the
    vision run, then one touch run per threshold ("next in the list" after a rejection), and with
    ``touch_retry`` one more per threshold with the touch-guided retry (policy.touch_retry); with ``ranker`` (a depth-only
    model) one more vision run whose candidates that model ranks before closing (the GQ-CNN-style baseline) and one more
    touch run per threshold on that ranking. Returns the rows and the touch decision latencies."""
    from hal.sim.world import SimulationDivergedError

    rows: list[dict[str, Any]] = []
    decisions: dict[float, list[float]] = {t: [] for t in thresholds}
    t_all = time.perf_counter()
    for i, seed in enumerate(seeds):
        task = TASKS[i % len(TASKS)]
        row: dict[str, Any] = {"seed": seed, "task": task}
        try:
            if oracle_trials > 0:
                row["oracle_possible"] = trig.task_oracle(seed, task, oracle_trials)["possible"]
            res = trig.run(seed, task, {"strategy": "vision"}, scorer)
            row["vision"] = bool(res.oracle_success) if res.committed else False
            row["vision_task"] = bool(res.task_success)
            # taxel coverage: did a held grasp touch any taxel when it closed (the tactile channel is empty otherwise)
            row["vision_held_contacts"] = res.chosen.n_contacts if row["vision"] and res.chosen is not None else None
            row["task_possible"] = trig.task_possible(task)
            row["candidates"] = res.n_candidates
            if ranker is not None:
                res = trig.run(seed, task, {"strategy": "vision"}, scorer, ranker=ranker)
                row["vision_learned"] = bool(res.oracle_success) if res.committed else False
                row["vision_learned_task"] = bool(res.task_success)
            for thr in thresholds:
                res = trig.run(seed, task, {"strategy": "touch", "max_attempts": max_attempts, "threshold": thr,
                                            "on_exhausted": on_exhausted}, scorer)
                row[f"touch@{thr}"] = bool(res.oracle_success) if res.committed else False
                row[f"touch_task@{thr}"] = bool(res.task_success)
                row[f"closes@{thr}"] = len([a for a in res.attempts if a.outcome is not None])
                decisions[thr] += [a.decision_s for a in res.attempts if a.outcome is not None]
                if ranker is not None:  # touch verification on top of the depth-only ranking (GQ-CNN order, then touch)
                    res = trig.run(seed, task, {"strategy": "touch", "max_attempts": max_attempts, "threshold": thr,
                                                "on_exhausted": on_exhausted}, scorer, ranker=ranker)
                    row[f"touch_learned@{thr}"] = bool(res.oracle_success) if res.committed else False
                    row[f"touch_learned_task@{thr}"] = bool(res.task_success)
                if touch_retry:
                    res = trig.run(seed, task, {"strategy": "touch", "max_attempts": max_attempts, "threshold": thr,
                                                "on_exhausted": on_exhausted, "retry": "touch"}, scorer)
                    row[f"touch_retry@{thr}"] = bool(res.oracle_success) if res.committed else False
                    row[f"touch_retry_task@{thr}"] = bool(res.task_success)
                    row[f"touch_retry_corrections@{thr}"] = sum(a.candidate.retry_of is not None for a in res.attempts)
        except SimulationDivergedError as exc:
            row["invalid"] = str(exc)
        rows.append(row)
        if (i + 1) % 10 == 0 or i + 1 == len(seeds):
            ok = [r for r in rows if "invalid" not in r]
            touch = ", ".join(f"touch@{t} {sum(r[f'touch@{t}'] for r in ok)}" for t in thresholds)
            print(f"  {label}: {i + 1}/{len(seeds)} scenes ({time.perf_counter() - t_all:.0f} s): vision "
                  f"{sum(r['vision'] for r in ok)}, {touch} of {len(ok)}", flush=True)
    return {"rows": rows, "decisions_s": decisions}


def add_rig_arguments(ap: argparse.ArgumentParser, *, rows: str = "every scene's row") -> None:
    """The flags every benchmark on the trial rig shares: ``--planner-option`` (see :func:`planner_options`) and
    ``--rows-out``."""
    ap.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                    help="a planner config field (VALUE read as JSON), e.g. task_footprint=false; repeatable")
    ap.add_argument("--rows-out", default=None, metavar="FILE.jsonl", help=f"also write {rows} as JSON lines")


def planner_options(pairs: list[str]) -> dict[str, Any]:
    """``["task_footprint=false", ...]`` as planner config fields (each value read as JSON, else kept as text)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"--planner-option wants KEY=VALUE, got {pair!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def paired_bootstrap_ci95(rows: list[dict[str, Any]], key_a: str, key_b: str, *, n_boot: int = 10000,
                          seed: int = 0) -> tuple[float, float]:
    """95 % interval of mean(a) - mean(b) over the valid scenes, resampling scenes (the pairs stay together)."""
    ok = [r for r in rows if "invalid" not in r]
    if not ok:
        return float("nan"), float("nan")
    d = np.array([float(r[key_a]) - float(r[key_b]) for r in ok])
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(n_boot, len(d)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def rates(rows: list[dict[str, Any]], key: str) -> float:
    ok = [r for r in rows if "invalid" not in r]
    return sum(r[key] for r in ok) / len(ok) if ok else float("nan")


# ------------------------------------------------------------------------------------------------------------------ status


def status_latency(model: Path, grasps: int, rate_hz: float, log_dir: Path, *, worker_nice: int,
                   regime: str = "nominal", objects_dir: str | None = None) -> dict[str, Any]:
    import httpx

    from runtime.daemon.config import sim_config
    from runtime.daemon.server import ServerThread

    cfg = sim_config({"model": {"path": str(model)}, "log": {"dir": str(log_dir), "durable": True},
                      "api": {"bind": "127.0.0.1:0", "worker_nice": worker_nice},
                      "sim": {"seed": 70000, "world": {"split": "test", "regime": regime,
                                                       **({} if objects_dir is None else {"objects_dir": objects_dir,
                                                                                          "objects_split": "all"})}}})
    # as `vtgrasp daemon` runs: the API in this process, the service (devices, sim, model, log) in a worker process
    lat: list[float] = []
    busy_lat: list[float] = []
    with ServerThread(cfg, split=True) as server:
        server.service.wait_ready(300)
        url = server.url
        with httpx.Client(base_url=url, timeout=10.0) as c:
            while c.get("/status").json()["state"] != "ready":
                time.sleep(0.2)
            stop = threading.Event()

            def hammer() -> None:
                with httpx.Client(base_url=url, timeout=10.0) as h:
                    period = 1.0 / rate_hz
                    nxt = time.perf_counter()
                    while not stop.is_set():
                        t0 = time.perf_counter()
                        st = h.get("/status").json()
                        dt = time.perf_counter() - t0
                        lat.append(dt)
                        if st["state"] == "busy":
                            busy_lat.append(dt)
                        nxt += period
                        time.sleep(max(0.0, nxt - time.perf_counter()))

            th = threading.Thread(target=hammer, daemon=True)
            th.start()
            t0 = time.perf_counter()
            outcomes = []
            for k in range(grasps):
                job = c.post("/grasps", json={"task": TASKS[k % 4]}).json()
                while job["state"] != "done":
                    job = c.get(f"/grasps/{job['id']}", params={"wait_s": 5}).json()
                outcomes.append(job["outcome"])
            wall = time.perf_counter() - t0
            stop.set()
            th.join(5)
    return {"all_s": lat, "busy_s": busy_lat, "wall_s": wall, "outcomes": outcomes, "rate_hz": len(lat) / wall if wall else 0}


# ------------------------------------------------------------------------------------------------------------------ main


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed-base", "--seed0", dest="seed0", type=int, default=50000, help="first scene seed of the trials")
    ap.add_argument("--planner", default="pinch", help="planner type string (perception.planner.PLANNERS), e.g. antipodal")
    add_rig_arguments(ap, rows="every trial scene's row (seed, task, each strategy's held and task result)")
    ap.add_argument("--model", default=None)
    ap.add_argument("--train-from", default=None, help="train the model on this dataset")
    ap.add_argument("--collect-scenes", type=int, default=60, help="without a model or dataset: collect this many scenes")
    ap.add_argument("--epochs", type=int, default=25)
    ap.add_argument("--view", default="crop", choices=("full", "crop"), help="encoder view of a model trained here")
    ap.add_argument("--size", default="64x64", help="encoder output HxW of a model trained here")
    ap.add_argument("--max-attempts", type=int, default=3)
    ap.add_argument("--on-exhausted", default="best", choices=("fail", "best"),
                    help="touch: when every close is rejected, lift nothing or the best-scored one")
    ap.add_argument("--thresholds", default="0.5,0.6,0.7,0.8,0.9", help="touch thresholds to choose from on validation scenes")
    ap.add_argument("--val-trials", type=int, default=30, help="validation scenes for the threshold choice")
    ap.add_argument("--val-seed0", type=int, default=40000)
    ap.add_argument("--objects", default="3,5", help="objects per scene, LOW,HIGH (clutter)")
    ap.add_argument("--extrinsics-error-mm", type=float, default=0.0,
                    help="hand-eye calibration error: the camera pose the robot believes is this far off (direction per scene)")
    ap.add_argument("--extrinsics-error-deg", type=float, default=0.0, help="... and turned by this angle")
    ap.add_argument("--regime", default="nominal", choices=("nominal", "realistic"),
                    help="simulation regime of the trials and the status daemon (hal.sim.regime, docs/regime.md)")
    ap.add_argument("--objects-dir", default=None, metavar="DIR",
                    help="trial scenes from this folder of URDF / OBJ / STL / GLB files, every file of it (docs/objects.md)")
    ap.add_argument("--oracle-trials", type=int, default=0, metavar="K",
                    help="pinch-oracle trials per trial scene on the task's compatible parts: the task rates are also given "
                         "over the scenes where one did the task (…_oracle_possible); 0: no oracle")
    ap.add_argument("--status-grasps", type=int, default=4)
    ap.add_argument("--status-rate-hz", type=float, default=100.0)
    ap.add_argument("--work-dir", default=None, help="where collected data and trained models go (default: a temp dir)")
    ap.add_argument("--latency-only", action="store_true", help="skip the success-rate trials (status and decision latency only)")
    ap.add_argument("--ranker-model", default=None, metavar="MODEL.onnx",
                    help="a depth-only model (vtgrasp train --representation none) that ranks the candidates before closing: "
                         "one more run per scene, the stronger vision baseline (vision_learned_success_rate)")
    ap.add_argument("--no-touch-retry", action="store_true",
                    help="skip the third run per scene (touch verification with the touch-guided retry, policy.touch_retry)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="bench-runtime-"))
    work.mkdir(parents=True, exist_ok=True)

    if args.model:
        model, model_src = Path(args.model), "given"
    elif DEFAULT_MODEL_PATH.is_file() and not args.train_from:
        model, model_src = DEFAULT_MODEL_PATH, "shipped default"
    else:
        data = Path(args.train_from) if args.train_from else collect(work / "train-data", args.collect_scenes, seed=11)
        h, w = (int(x) for x in args.size.split("x"))
        enc = {"representation": "constant", "view": args.view, "output_height_px": h, "output_width_px": w}
        model, model_src = train_model(data, work, epochs=args.epochs, seed=0, encoder=enc), f"trained here on {data}"
    print(f"model: {model} ({model_src})", flush=True)

    lo, hi = (int(x) for x in args.objects.split(","))
    from policy.predictor import GraspPredictor
    from policy.selection import ModelScorer

    scorer = ModelScorer(GraspPredictor(model))
    ranker = None if args.ranker_model is None else ModelScorer(GraspPredictor(args.ranker_model))
    objects_dir = None if args.objects_dir is None else str(Path(args.objects_dir).resolve())  # the daemon's worker reads it too
    trig = TrialRig((lo, hi), extrinsics_error_m=args.extrinsics_error_mm / 1e3,
                    extrinsics_error_rad=np.deg2rad(args.extrinsics_error_deg), planner=args.planner, regime=args.regime,
                    objects_dir=objects_dir, planner_options=planner_options(args.planner_option))
    from hal.sim.mesh_objects import objects_report

    objects = objects_report(trig.world.library)  # {} on the library; with --objects-dir what loaded and what was rejected
    if objects:
        print(f"objects from {objects['objects_dir']}: {objects['objects_loaded']}; rejected: "
              + ("; ".join(f"{r['file']} ({r['reason']})" for r in objects["objects_rejected"]) or "none"), flush=True)
    thresholds = [float(x) for x in args.thresholds.split(",")]
    if args.latency_only:
        args.trials, args.val_trials, thresholds = 10, 0, thresholds[:1]  # a few closes for the decision latency
    # the touch threshold is chosen on validation scenes (seeds apart from the trials'), never on the trials themselves
    if len(thresholds) > 1 and args.val_trials > 0:
        val = run_trials(trig, scorer, list(range(args.val_seed0, args.val_seed0 + args.val_trials)), thresholds,
                         args.max_attempts, "validation", args.on_exhausted)
        chosen = max(thresholds, key=lambda t: (rates(val["rows"], f"touch@{t}"), -t))
        val_rates = {t: rates(val["rows"], f"touch@{t}") for t in thresholds}
        print(f"threshold chosen on {args.val_trials} validation scenes: {chosen} (touch success by threshold: {val_rates}; "
              f"vision {rates(val['rows'], 'vision'):.2f})", flush=True)
    else:
        chosen = thresholds[0]
    t0 = time.perf_counter()
    trials = run_trials(trig, scorer, list(range(args.seed0, args.seed0 + args.trials)), [chosen], args.max_attempts, "trials",
                        args.on_exhausted, touch_retry=not args.no_touch_retry, ranker=ranker, oracle_trials=args.oracle_trials)
    if args.rows_out:
        Path(args.rows_out).write_text("".join(json.dumps(r) + "\n" for r in trials["rows"]))
    trig.close()
    trials_wall = time.perf_counter() - t0
    ok = [r for r in trials["rows"] if "invalid" not in r]
    n = len(ok)
    vision = rates(trials["rows"], "vision")
    touch = rates(trials["rows"], f"touch@{chosen}")
    closes = statistics.mean(r[f"closes@{chosen}"] for r in ok) if ok else 0.0
    dec_ms = [1e3 * d for d in trials["decisions_s"][chosen]]
    print(f"\nclosed-loop sim, {n} held-out scenes ({len(trials['rows']) - n} invalid), {lo}-{hi} objects, D435 noise, "
          f"hand-eye error {args.extrinsics_error_mm} mm / {args.extrinsics_error_deg} deg, regime {args.regime}:")
    print(f"  vision only (top candidate):   first committed lift held {vision:.3f}")
    print(f"  touch-verified (threshold {chosen}, <= {args.max_attempts} closes, then {args.on_exhausted}): "
          f"first committed lift held {touch:.3f}  "
          f"({100 * (touch - vision):+.1f} points; {closes:.2f} closes per scene)")
    # the headroom: a scene where the planner finds no candidate fails both ways, so touch can gain only where one exists
    with_cand = [r for r in ok if r.get("candidates", 0) > 0]
    vision_c = sum(r["vision"] for r in with_cand) / len(with_cand) if with_cand else float("nan")
    touch_c = sum(r[f"touch@{chosen}"] for r in with_cand) / len(with_cand) if with_cand else float("nan")
    ceiling = len(with_cand) / n if n else float("nan")
    print(f"  scenes with at least one candidate: {len(with_cand)} of {n} (the most either strategy can reach: {ceiling:.3f}); "
          f"on those, vision {vision_c:.3f}, touch {touch_c:.3f}")
    possible = [r for r in ok if r.get("task_possible")]

    def task_rate(rs: list[dict[str, Any]], key: str) -> float:
        return sum(r[key] for r in rs) / len(rs) if rs else float("nan")

    task_vision = task_rate(possible, "vision_task")
    task_touch = task_rate(possible, f"touch_task@{chosen}")
    by_task = {t: [r for r in possible if r["task"] == t] for t in TASKS}
    print(f"  task success (held, gripped on task-compatible parts) on the {len(possible)} scenes where the task is possible: "
          f"vision {task_vision:.3f}, touch {task_touch:.3f}; per task: "
          + ", ".join(f"{t} {task_rate(rs, 'vision_task'):.2f}/{task_rate(rs, f'touch_task@{chosen}'):.2f} of {len(rs)}"
                      for t, rs in by_task.items()))
    gain_ci = paired_bootstrap_ci95(trials["rows"], f"touch@{chosen}", "vision")
    print(f"  touch - vision: {100 * (touch - vision):+.1f} points, paired bootstrap 95 % interval "
          f"[{100 * gain_ci[0]:+.1f}, {100 * gain_ci[1]:+.1f}]")
    retry_doc: dict[str, Any] = {}
    if not args.no_touch_retry and ok:
        retry = rates(trials["rows"], f"touch_retry@{chosen}")
        retry_ci = paired_bootstrap_ci95(trials["rows"], f"touch_retry@{chosen}", f"touch@{chosen}")
        corrections = statistics.mean(r[f"touch_retry_corrections@{chosen}"] for r in ok)
        retry_task = task_rate(possible, f"touch_retry_task@{chosen}")
        print(f"  touch-verified with the touch-guided retry: held {retry:.3f} ({100 * (retry - touch):+.1f} points vs next in "
              f"the list, 95 % [{100 * retry_ci[0]:+.1f}, {100 * retry_ci[1]:+.1f}]; {corrections:.2f} corrected grasps per "
              f"scene); task success {retry_task:.3f}")
        retry_doc = {"touch_retry_success_rate": round(retry, 4), "touch_retry_gain_vs_next_points": round(100 * (retry - touch), 2),
                     "touch_retry_gain_vs_next_ci95": [round(100 * retry_ci[0], 2), round(100 * retry_ci[1], 2)],
                     "touch_retry_corrections_per_trial": round(corrections, 3),
                     "task_success_rate_touch_retry": round(retry_task, 4)}
    learned_doc: dict[str, Any] = {}
    if ranker is not None and ok:
        learned = rates(trials["rows"], "vision_learned")
        learned_task = task_rate(possible, "vision_learned_task")
        learned_ci = paired_bootstrap_ci95(trials["rows"], f"touch@{chosen}", "vision_learned")
        print(f"  vision, candidates ranked by the depth-only model {args.ranker_model}: held {learned:.3f}; touch - it: "
              f"{100 * (touch - learned):+.1f} points (95 % [{100 * learned_ci[0]:+.1f}, {100 * learned_ci[1]:+.1f}]); "
              f"task success {learned_task:.3f}")
        both = rates(trials["rows"], f"touch_learned@{chosen}")
        both_task = task_rate(possible, f"touch_learned_task@{chosen}")
        both_ci = paired_bootstrap_ci95(trials["rows"], f"touch_learned@{chosen}", "vision_learned")
        print(f"  touch-verified on top of that ranking (threshold {chosen}): held {both:.3f} ({100 * (both - learned):+.1f} "
              f"points over the learned ranking alone, 95 % [{100 * both_ci[0]:+.1f}, {100 * both_ci[1]:+.1f}]); task success "
              f"{both_task:.3f}")
        learned_doc = {"vision_learned_success_rate": round(learned, 4), "task_success_rate_vision_learned": round(learned_task, 4),
                       "touch_vs_vision_learned_ci95": [round(100 * learned_ci[0], 2), round(100 * learned_ci[1], 2)],
                       "touch_learned_success_rate": round(both, 4), "task_success_rate_touch_learned": round(both_task, 4),
                       "touch_learned_gain_vs_vision_learned_ci95": [round(100 * both_ci[0], 2), round(100 * both_ci[1], 2)],
                       "task_success_rate_vision_learned_by_task": {t: round(task_rate(rs, "vision_learned_task"), 4)
                                                                     for t, rs in by_task.items()},
                       "task_success_rate_touch_learned_by_task": {t: round(task_rate(rs, f"touch_learned_task@{chosen}"), 4)
                                                                    for t, rs in by_task.items()},
                       "ranker_model": args.ranker_model}
    oracle_doc: dict[str, Any] = {}
    if args.oracle_trials > 0:
        doable = [r for r in possible if r.get("oracle_possible")]
        keys = {"vision": "vision_task", "touch": f"touch_task@{chosen}"}
        if ranker is not None:
            keys.update(vision_learned="vision_learned_task", touch_learned=f"touch_learned_task@{chosen}")
        oracle_doc = {"oracle_trials": args.oracle_trials, "task_oracle_possible_scenes": len(doable),
                      "task_oracle_possible_scenes_by_task": {t: len([r for r in doable if r["task"] == t]) for t in TASKS}}
        for name, key in keys.items():
            oracle_doc[f"task_success_rate_{name}_oracle_possible"] = round(task_rate(doable, key), 4)
            oracle_doc[f"task_success_rate_{name}_oracle_possible_by_task"] = {
                t: round(task_rate([r for r in doable if r["task"] == t], key), 4) for t in TASKS}
        print(f"  over the {len(doable)} scenes where the pinch oracle did the task ({args.oracle_trials} trials; by task "
              f"{oracle_doc['task_oracle_possible_scenes_by_task']}): task success "
              + ", ".join(f"{name} {oracle_doc[f'task_success_rate_{name}_oracle_possible']:.3f}" for name in keys))
    held = [r["vision_held_contacts"] for r in ok if r.get("vision_held_contacts") is not None]
    contact_rate = sum(1 for c in held if c > 0) / len(held) if held else float("nan")
    print(f"  taxel coverage: {sum(1 for c in held if c > 0)} of {len(held)} held vision grasps touched a taxel ({contact_rate:.3f})")
    print(f"  decision latency (tactile frame -> decision), {len(dec_ms)} closes: p50 {pct(dec_ms, 50):.2f} ms, "
          f"p99 {pct(dec_ms, 99):.2f} ms")

    status = {}
    for nice in (0, 10):  # the sim daemon's default niceness of the worker process is 10; 0 for comparison
        st = status_latency(model, args.status_grasps, args.status_rate_hz, work / f"status-log-{nice}", worker_nice=nice,
                            regime=args.regime, objects_dir=objects_dir)
        all_ms = [1e3 * x for x in st["all_s"]]
        busy_ms = [1e3 * x for x in st["busy_s"]]
        status[nice] = {"p50": pct(all_ms, 50), "p99": pct(all_ms, 99), "busy_p99": pct(busy_ms, 99), "n": len(all_ms),
                        "rate": st["rate_hz"]}
        print(f"  GET /status at {st['rate_hz']:.0f} req/s over {st['wall_s']:.0f} s of grasps ({st['outcomes']}), worker nice "
              f"{nice}: p50 {pct(all_ms, 50):.2f} ms, p99 {pct(all_ms, 99):.2f} ms; while busy ({len(busy_ms)}): "
              f"p50 {pct(busy_ms, 50):.2f} ms, p99 {pct(busy_ms, 99):.2f} ms", flush=True)
    sd = status[10]
    doc = {
        "touch_success_rate": round(touch, 4), "vision_success_rate": round(vision, 4), "trials": n,
        "invalid_trials": len(trials["rows"]) - n, "improvement_points": round(100 * (touch - vision), 2),
        "decision_ms_p50": round(pct(dec_ms, 50), 3), "decision_ms_p99": round(pct(dec_ms, 99), 3), "decisions": len(dec_ms),
        "status_ms_p50": round(sd["p50"], 3), "status_ms_p99": round(sd["p99"], 3), "status_busy_ms_p99": round(sd["busy_p99"], 3),
        "status_requests": sd["n"], "status_rate_hz": round(sd["rate"], 1),
        "status_ms_p99_worker_nice0": round(status[0]["p99"], 3), "touch_closes_per_trial": round(closes, 3), "threshold": chosen,
        "trials_wall_s": round(trials_wall, 1), "model": str(model), "model_source": model_src,
        "objects": [lo, hi], "max_attempts": args.max_attempts, "on_exhausted": args.on_exhausted,
        "extrinsics_error_mm": args.extrinsics_error_mm, "regime": args.regime,
        "extrinsics_error_deg": args.extrinsics_error_deg,
        "scenes_with_candidate": len(with_cand), "success_ceiling": round(ceiling, 4),
        "vision_success_rate_with_candidate": round(vision_c, 4), "touch_success_rate_with_candidate": round(touch_c, 4),
        "planner": args.planner, "planner_options": planner_options(args.planner_option), "seed_base": args.seed0,
        "device_error_runs": len(trig.device_errors),
        "task_success_rate_vision": round(task_vision, 4), "task_success_rate_touch": round(task_touch, 4),
        "task_possible_scenes": len(possible),
        "task_success_rate_vision_all_scenes": round(task_rate(ok, "vision_task"), 4),
        "task_success_rate_touch_all_scenes": round(task_rate(ok, f"touch_task@{chosen}"), 4),
        "task_success_rate_vision_by_task": {t: round(task_rate(rs, "vision_task"), 4) for t, rs in by_task.items()},
        "task_success_rate_touch_by_task": {t: round(task_rate(rs, f"touch_task@{chosen}"), 4) for t, rs in by_task.items()},
        "task_possible_scenes_by_task": {t: len(rs) for t, rs in by_task.items()},
        "gain_ci95": [round(100 * gain_ci[0], 2), round(100 * gain_ci[1], 2)],  # touch - vision, points
        "taxel_contact_rate_held": round(contact_rate, 4), "held_vision_grasps": len(held),
        **retry_doc, **learned_doc, **oracle_doc,
    }
    if objects:
        doc.update({"objects_dir": objects["objects_dir"], "objects_loaded": objects["objects_loaded"],
                    "objects_rejected": objects["objects_rejected"]})
    print(json.dumps(_finite(doc)))
    return 0


def _finite(x: Any) -> Any:
    """NaN (a rate over no scene) as null: the JSON line stays strict JSON."""
    if isinstance(x, float) and not np.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return x


if __name__ == "__main__":
    sys.exit(main())
