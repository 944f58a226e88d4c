"""The main job in sim, for ``make demo``: the daemon's service grasps objects in a few seeded scenes, a summary comes back
and pictures of the visuotactile inputs of every attempt are written.

    from runtime.daemon.demo import run_sim_demo
    summary = run_sim_demo(scenes=8, seed=0, out_dir="runs/demo")      # the shipped default model unless model_path=...

The service is the daemon's own (:class:`~runtime.daemon.service.DaemonService`, the same worker, selection loop and attempt
log), driven in this process without HTTP. Per attempt, under ``out_dir/pictures``:

- ``<job>-a<k>-tactile.png``: the scene, each tactile channel of the closed grasp over it, and all of them overlaid;
- ``<job>-a<k>-input.png``: the network input channels as the model sees them (depth, tactile, task), side by side;
- ``<job>-candidates.png``: the ranked grasp candidates on the scene (green best .. red worst).

The attempts are logged in ``out_dir/grasps`` (the dataset format), like the daemon's. ``out_dir/report.html`` is one
self-contained page (pictures inlined) of every scene: the result table, the latencies, and per attempt the live page's
pictures (runtime.daemon.live: the depth image with the candidates and the gripper drawn at the grasp tried, the tactile
channels over it, the task map), P(success) against the threshold and the decision.
"""

from __future__ import annotations

import html
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from policy.selection import TASKS, SelectionResult
from runtime.daemon.config import DEFAULT_MODEL_PATH, DEFAULT_RANKER_PATH, sim_config
from runtime.daemon.live import report_picture_uri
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


def run_sim_demo(*, scenes: int = 8, seed: int = 0, model_path: str | Path | None = None, out_dir: str | Path = "runs/demo",
                 tasks: tuple[str, ...] = TASKS, timeout_s: float = 600.0, pictures: bool = True,
                 report: bool = True, ranker_path: str | Path | None = DEFAULT_RANKER_PATH) -> dict[str, Any]:
    """Run ``scenes`` seeded sim grasps (scene seeds ``seed``, ``seed + 1``, ...; tasks in turn) through the daemon's service.
    Returns the summary (per grasp: outcome, attempts, success, task success, latencies; totals), pictures under
    ``out_dir/pictures`` and (``report``) the HTML report ``out_dir/report.html`` (``summary["report"]``). Raises
    ConfigError when the model is missing or invalid (the shipped default needs collected data)."""
    out = Path(out_dir)
    model = Path(model_path) if model_path is not None else DEFAULT_MODEL_PATH
    # the depth-only ranker orders the candidates before any close, as a lab would run it (the largest closed-loop gain
    # measured: docs/benchmarks.md); ranker_path=None: the planner's order, as the daemon's default config
    cfg = sim_config({"model": {"path": str(model)}, "log": {"dir": str(out / "grasps")}, "sim": {"seed": int(seed)},
                      "api": {"bind": "127.0.0.1:0"}, "ranker": {"path": None if ranker_path is None else str(ranker_path)}})
    service = DaemonService(cfg)
    writer = PictureWriter(service, out / "pictures")
    if pictures:
        service.on_result = writer
    t0 = time.perf_counter()
    service.start()
    rows: list[dict[str, Any]] = []
    views: dict[str, list[dict[str, Any]]] = {}
    try:
        if not service.wait_ready(timeout_s):
            raise TimeoutError(f"the service did not start within {timeout_s} s")
        for k in range(int(scenes)):
            job = service.submit_grasp(tasks[k % len(tasks)], seed=int(seed) + k)
            if not job.done.wait(timeout_s):
                service.abort()
                job.done.wait(30.0)
            closed = [a for a in job.attempts if a["skipped"] is None]
            views[job.id] = [v for v in service.attempt_views(len(job.attempts) + 1, pictures=True) if v["job_id"] == job.id][::-1]
            rows.append({
                "job": job.id, "seed": job.seed, "task": job.task, "outcome": job.outcome, "reason": job.reason,
                "attempts": len(closed), "success": (job.result or {}).get("oracle_success"),
                "task_success": (job.result or {}).get("task_success"),
                "decision_ms": [a["decision_ms"] for a in closed],
                "probabilities": [a["success_probability"] for a in closed],
                "grasp_s": (job.result or {}).get("timings_s", {}).get("total_s"),
                "plan_s": (job.result or {}).get("timings_s", {}).get("plan_s"),
            })
    finally:
        service.shutdown()
    decided = [d for r in rows for d in r["decision_ms"]]
    finished = [r for r in rows if r["outcome"] in ("success", "failure")]
    summary = {
        "demo": "task-aware tactile-visual grasping, sim daemon", "model": service.model.version, "scenes": len(rows),
        "ranker": None if ranker_path is None else Path(ranker_path).name,
        "grasps": rows,
        "success_rate": (sum(bool(r["success"]) for r in finished) / len(finished)) if finished else None,
        "task_success_rate": (sum(bool(r["task_success"]) for r in finished) / len(finished)) if finished else None,
        "attempts": sum(r["attempts"] for r in rows),
        "decision_ms_p50": float(np.percentile(decided, 50)) if decided else None,
        "decision_ms_max": max(decided) if decided else None,
        "pictures": sorted(writer.written), "log_dir": str(out / "grasps"), "wall_s": round(time.perf_counter() - t0, 2),
    }
    summary["report"] = str(write_report(out / "report.html", summary, views)) if report else None
    return summary


def _cell(x: Any) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.3g}"
    if isinstance(x, list):
        return ", ".join(_cell(v) for v in x) or "none"
    return html.escape(str(x))


REPORT_CSS = """body{font-family:system-ui,sans-serif;margin:1em 2em;color:#1d2330}table{border-collapse:collapse;margin:.5em 0}
td,th{padding:.2em .6em;border-bottom:1px solid #dde;text-align:left;font-size:.9em}section{margin:1.2em 0}
.attempt{border:1px solid #dde;border-radius:6px;padding:.4em .7em;margin:.5em 0}.chosen{border:2px solid #2e8b57}
.pictures{display:flex;gap:.5em;flex-wrap:wrap}img{max-width:420px;width:100%;border:1px solid #ccd}
figure{margin:0;max-width:420px}figcaption{font-size:.8em;color:#556}.success{color:#2e8b57}.failure,.error,.aborted{color:#c0392b}"""
CAPTIONS = {"scene": "depth image, candidates (green best .. red worst), the gripper at the grasp tried",
            "tactile": "tactile channels over the image", "task": "task map over the image"}


def write_report(path: str | Path, summary: dict[str, Any], views: dict[str, list[dict[str, Any]]]) -> Path:
    """One self-contained HTML file (no external resources: the pictures are data: URIs) of a demo run."""
    e = html.escape
    head = ["seed", "task", "outcome", "closed grasps", "oracle success", "task success", "P(success) per grasp",
            "decision ms", "plan s", "grasp s"]
    rows = "".join(
        f"<tr><td>{r['seed']}</td><td>{e(str(r['task']))}</td><td class='{e(str(r['outcome']))}'>{e(str(r['outcome']))}</td>"
        f"<td>{r['attempts']}</td><td>{_cell(r['success'])}</td><td>{_cell(r['task_success'])}</td>"
        f"<td>{_cell(r['probabilities'])}</td><td>{_cell(r['decision_ms'])}</td><td>{_cell(r.get('plan_s'))}</td>"
        f"<td>{_cell(r['grasp_s'])}</td></tr>" for r in summary["grasps"])
    totals = {k: summary.get(k) for k in ("success_rate", "task_success_rate", "attempts", "decision_ms_p50", "decision_ms_max",
                                           "wall_s")}
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>vtgrasp demo report</title>"
             f"<style>{REPORT_CSS}</style></head><body><h1>vtgrasp demo: {e(summary['demo'])}</h1>",
             f"<p>model <code>{e(summary['model'])}</code> · {summary['scenes']} scenes · written "
             f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}</p>",
             "<table id='totals'>" + "".join(f"<tr><th>{e(k)}</th><td>{_cell(v)}</td></tr>" for k, v in totals.items()) + "</table>",
             "<h2>Results</h2><table id='results'><thead><tr>" + "".join(f"<th>{e(h)}</th>" for h in head) +
             f"</tr></thead><tbody>{rows}</tbody></table>"]
    for r in summary["grasps"]:
        parts.append(f"<section class='scene' id='job-{e(str(r['job']))}'><h2>seed {r['seed']}, task {e(str(r['task']))}: "
                     f"<span class='{e(str(r['outcome']))}'>{e(str(r['outcome']))}</span></h2>"
                     f"<p>{e(str(r['reason'] or ''))}</p>")
        for v in views.get(r["job"], []):
            verdict = ("no candidate tried" if v["attempt_index"] is None else
                       "committed" if v["committed"] else f"skipped ({v['skipped']})" if v["skipped"] else "rejected")
            figs = "".join(f"<figure><img class='{k}' alt='{k}' src='{report_picture_uri(png)}'><figcaption>{e(CAPTIONS[k])}"
                           f"</figcaption></figure>" for k, png in v["pictures"].items())
            title = "" if v["attempt_index"] is None else f"attempt {v['attempt_index'] + 1} of {v['n_attempts']}: "
            parts.append(f"<div class='attempt{' chosen' if v['chosen'] else ''}'><h3>{title}{e(verdict)}"
                         f"{' (chosen)' if v['chosen'] else ''}</h3><p>P(success) {_cell(v['success_probability'])} · "
                         f"threshold {_cell(v['threshold'])} · decision {_cell(v['decision_ms'])} ms · "
                         f"{_cell(v['n_contacts'])} taxels in contact · held {_cell(v['held'])} · "
                         f"oracle success {_cell(v['oracle_success'])}</p><div class='pictures'>{figs}</div></div>")
        parts.append("</section>")
    parts.append("</body></html>")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(parts), encoding="utf-8")
    return p


__all__ = ["PictureWriter", "run_sim_demo", "write_report"]
