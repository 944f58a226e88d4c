"""The main job in sim, for ``make demo``: the daemon's service grasps objects in a few seeded scenes, a summary comes back
and pictures of the visuotactile inputs of every attempt are written.

    from runtime.daemon.demo import run_sim_demo
    summary = run_sim_demo(scenes=3, seed=0, out_dir="runs/demo")      # the shipped default model unless model_path=...

The service is the daemon's own (:class:`~runtime.daemon.service.DaemonService`, the same worker, selection loop and attempt
log), driven in this process without HTTP. Per attempt, under ``out_dir/pictures``:

- ``<job>-a<k>-tactile.png``: the scene, each tactile channel of the closed grasp over it, and all of them overlaid;
- ``<job>-a<k>-input.png``: the network input channels as the model sees them (depth, tactile, task), side by side;
- ``<job>-candidates.png``: the ranked grasp candidates on the scene (green best .. red worst).

The attempts are logged in ``out_dir/grasps`` (the dataset format), like the daemon's.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from policy.selection import TASKS, SelectionResult
from runtime.daemon.config import DEFAULT_MODEL_PATH, sim_config
from runtime.daemon.service import DaemonService, Job

log = logging.getLogger(__name__)


def _channel_tiles(x: Any, names: tuple[str, ...], *, tile_width: int = 320) -> Any:
    import cv2

    from perception.viz import _label

    tiles = []
    for name, ch in zip(names, np.asarray(x, dtype=np.float32), strict=True):
        lo, hi = float(ch.min()), float(ch.max())
        g = np.zeros(ch.shape, np.uint8) if hi <= lo else ((ch - lo) / (hi - lo) * 255.0).astype(np.uint8)
        img = cv2.resize(np.repeat(g[:, :, None], 3, axis=2), (tile_width, int(round(ch.shape[0] * tile_width / ch.shape[1]))),
                         interpolation=cv2.INTER_NEAREST)
        tiles.append(_label(np.asarray(img, dtype=np.uint8), f"{name} [{lo:.2g}, {hi:.2g}]"))
    return np.concatenate(tiles, axis=1)


class PictureWriter:
    """Writes the pictures of every finished grasp (called by the service on its worker thread)."""

    def __init__(self, service: DaemonService, out_dir: Path) -> None:
        self.service = service
        self.out_dir = out_dir
        self.written: list[str] = []

    def __call__(self, job: Job, result: SelectionResult) -> None:
        from perception.viz import depth_to_bgr, draw_candidates, rgb_to_bgr, tactile_figure, write_png

        frame = result.frame
        if frame is None:
            return
        base = rgb_to_bgr(frame.rgb) if frame.rgb is not None else depth_to_bgr(frame.depth_m, frame.valid)
        if result.candidates:
            img = draw_candidates(base, [c.candidate for c in result.candidates], frame.intrinsics, frame.T_world_camera)
            self.written.append(str(write_png(self.out_dir / f"{job.id}-candidates.png", img)))
        scorer = self.service.model.scorer
        enc = scorer.encoder
        tactile_names = tuple(n for n in enc.channel_names if n not in ("depth", "task"))
        for a in result.attempts:
            if a.outcome is None:
                continue
            obs = a.outcome.observation
            stem = self.out_dir / f"{job.id}-a{a.index}"
            if tactile_names:
                maps = enc.tactile_maps_full(obs.frame, obs.taxel_positions_cam, obs.taxel_normals_cam, obs.contact,
                                             T_camera_wrist=obs.T_camera_wrist)
                self.written.append(str(write_png(f"{stem}-tactile.png", tactile_figure(base, maps, tactile_names))))
            x = scorer.encode(obs, result.task_map)
            self.written.append(str(write_png(f"{stem}-input.png", _channel_tiles(x, enc.channel_names))))


def run_sim_demo(*, scenes: int = 3, seed: int = 0, model_path: str | Path | None = None, out_dir: str | Path = "runs/demo",
                 tasks: tuple[str, ...] = TASKS, timeout_s: float = 600.0, pictures: bool = True) -> dict[str, Any]:
    """Run ``scenes`` seeded sim grasps (scene seeds ``seed``, ``seed + 1``, ...; tasks in turn) through the daemon's service.
    Returns the summary (per grasp: outcome, attempts, success, task success, latencies; totals), pictures under
    ``out_dir/pictures``. Raises ConfigError when the model is missing or invalid (the shipped default needs collected data)."""
    out = Path(out_dir)
    model = Path(model_path) if model_path is not None else DEFAULT_MODEL_PATH
    cfg = sim_config({"model": {"path": str(model)}, "log": {"dir": str(out / "grasps")}, "sim": {"seed": int(seed)},
                      "api": {"bind": "127.0.0.1:0"}})
    service = DaemonService(cfg)
    writer = PictureWriter(service, out / "pictures")
    if pictures:
        service.on_result = writer
    t0 = time.perf_counter()
    service.start()
    rows: list[dict[str, Any]] = []
    try:
        if not service.wait_ready(timeout_s):
            raise TimeoutError(f"the service did not start within {timeout_s} s")
        for k in range(int(scenes)):
            job = service.submit_grasp(tasks[k % len(tasks)], seed=int(seed) + k)
            if not job.done.wait(timeout_s):
                service.abort()
                job.done.wait(30.0)
            closed = [a for a in job.attempts if a["skipped"] is None]
            rows.append({
                "job": job.id, "seed": job.seed, "task": job.task, "outcome": job.outcome, "reason": job.reason,
                "attempts": len(closed), "success": (job.result or {}).get("oracle_success"),
                "task_success": (job.result or {}).get("task_success"),
                "decision_ms": [a["decision_ms"] for a in closed],
                "probabilities": [a["success_probability"] for a in closed],
                "grasp_s": (job.result or {}).get("timings_s", {}).get("total_s"),
            })
    finally:
        service.shutdown()
    decided = [d for r in rows for d in r["decision_ms"]]
    finished = [r for r in rows if r["outcome"] in ("success", "failure")]
    return {
        "demo": "task-aware tactile-visual grasping, sim daemon", "model": service.model.version, "scenes": len(rows),
        "grasps": rows,
        "success_rate": (sum(bool(r["success"]) for r in finished) / len(finished)) if finished else None,
        "task_success_rate": (sum(bool(r["task_success"]) for r in finished) / len(finished)) if finished else None,
        "attempts": sum(r["attempts"] for r in rows),
        "decision_ms_p50": float(np.percentile(decided, 50)) if decided else None,
        "decision_ms_max": max(decided) if decided else None,
        "pictures": sorted(writer.written), "log_dir": str(out / "grasps"), "wall_s": round(time.perf_counter() - t0, 2),
    }


__all__ = ["PictureWriter", "run_sim_demo"]
