"""The live page: what the robot sees, served by the daemon itself on its port, behind the same token as the API.

    GET /                                    the page (runtime/daemon/static/index.html: plain HTML + JS, no build step, no CDN)
    GET /static/{file}                       its script and style sheet
    GET /live/state                          one JSON object the page polls: status, health, the job in flight, the recent
                                             attempt views (newest first, pictures by URL)
    GET /live/pictures/{view}/{kind}.png     a view's picture: ``scene`` (the depth image, every candidate, the gripper
                                             drawn at the one tried), ``tactile`` (the tactile channels over the image),
                                             ``task`` (the task map over the image)

An *attempt view* is one tried candidate of a finished grasp request, as plain JSON-safe values (P(success), the threshold,
the decision, the outcome, the latencies) plus its pictures as PNG bytes. The service keeps the last few
(:class:`ViewKeeper`, filled on the worker thread when a result is finished); with the worker in a process of its own
(runtime.daemon.remote) the pictures cross the pipe once per new view and are cached here, in the API process.

The same pictures go into ``make demo``'s report (runtime.daemon.demo), so the page and the report cannot disagree.
"""

from __future__ import annotations

import asyncio
import base64
import threading
import time
from collections import OrderedDict, deque
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from fastapi import APIRouter, HTTPException, Request
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, Response

from hal.geometry import invert
from perception.projection import project_points
from perception.viz import Image, _label, depth_to_bgr, draw_candidates, heat_overlay, overlay_all
from policy.selection import AttemptResult, SelectionResult

STATIC_DIR = Path(__file__).resolve().parent / "static"
STATIC_FILES = {"live.js": "text/javascript", "live.css": "text/css"}
PICTURE_KINDS = ("scene", "tactile", "task")
VIEW_HISTORY = 24  # attempt views kept by the service (a request tries up to selection.max_attempts candidates)
PICTURE_WIDTH_PX = 640  # wider pictures are scaled down to this: the contacts stay visible, a grasp's pictures stay small

# the gripper drawn at a grasp, in the wrist frame's terms (metres): a schematic, not the Robotiq's exact geometry
PALM_OFFSET_M = 0.06  # the palm sits this far behind the contacts along the approach
FINGER_SPREAD_M = 0.017  # fingers B and C sit this far either side of their midpoint (along wrist z)
WRIST_STUB_M = 0.05


# --------------------------------------------------------------------------------------------------------------------- pictures


def _project(points_world: Any, intrinsics: Any, T_world_camera: Any) -> tuple[list[tuple[int, int]], bool]:
    T_cw = invert(T_world_camera)
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    proj = project_points(pts @ T_cw[:3, :3].T + T_cw[:3, 3], intrinsics)
    return [(int(u), int(v)) for u, v in proj.pixel], bool(np.all(proj.in_image))


def draw_gripper(base: Image, candidate: Any, intrinsics: Any, T_world_camera: Any, *, color: tuple[int, int, int]) -> Image:
    """The three-finger gripper at a planned grasp, projected into the picture: palm, finger A to its contact, fingers B and
    C to theirs, and the wrist behind the palm."""
    out = base.copy()
    a, bc = np.asarray(candidate.contact_a_world), np.asarray(candidate.contact_bc_world)
    approach = np.asarray(candidate.approach_world)
    x = np.asarray(candidate.closing_axis_world)
    z = np.cross(x, approach)
    z = z / max(float(np.linalg.norm(z)), 1e-9)
    pa, pbc = a - PALM_OFFSET_M * approach, bc - PALM_OFFSET_M * approach
    mid = 0.5 * (pa + pbc)
    pts = [pa, a, pbc + FINGER_SPREAD_M * z, bc + FINGER_SPREAD_M * z, pbc - FINGER_SPREAD_M * z, bc - FINGER_SPREAD_M * z,
           mid, mid - WRIST_STUB_M * approach]
    px, _ = _project(pts, intrinsics, T_world_camera)
    h, w = out.shape[:2]
    if not any(0 <= u < w and 0 <= v < h for u, v in px):
        return out
    lines = [(0, 1), (2, 3), (4, 5), (0, 2), (0, 4), (2, 4), (6, 7)]
    for i, j in lines:
        cv2.line(out, px[i], px[j], (0, 0, 0), 5, cv2.LINE_AA)  # a dark outline keeps the gripper visible on any background
        cv2.line(out, px[i], px[j], color, 2, cv2.LINE_AA)
    for k in (1, 3, 5):
        cv2.circle(out, px[k], 4, color, -1, cv2.LINE_AA)
    return out


def _scale(img: Image, width: int = PICTURE_WIDTH_PX) -> Image:
    if img.shape[1] <= width:
        return img
    h = int(round(img.shape[0] * width / img.shape[1]))
    return np.asarray(cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA), dtype=np.uint8)


def png_bytes(img: Image) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError("OpenCV could not encode the PNG")
    return bytes(buf.tobytes())


def attempt_pictures(result: SelectionResult, attempt: AttemptResult | None, *, encoder: Any) -> dict[str, Image]:
    """The pictures of one attempt (``None``: the request's frame only, when no candidate was tried)."""
    frame = result.frame
    if frame is None:
        return {}
    base = depth_to_bgr(frame.depth_m, frame.valid)
    cands = [c.candidate for c in result.candidates]
    scene = draw_candidates(base, cands, frame.intrinsics, frame.T_world_camera) if cands else base.copy()
    out: dict[str, Image] = {}
    if attempt is not None:
        committed = attempt.committed
        color = (80, 220, 0) if committed else ((0, 170, 255) if attempt.outcome is not None else (160, 160, 160))
        scene = draw_gripper(scene, attempt.candidate.candidate, frame.intrinsics, frame.T_world_camera, color=color)
        verdict = "committed" if committed else ("skipped: " + attempt.skipped if attempt.skipped else "rejected")
        p = attempt.success_probability
        scene = _label(scene, f"attempt {attempt.index}: {verdict}" + ("" if p is None else f", P={p:.2f}"))
        obs = None if attempt.outcome is None else attempt.outcome.observation
        tactile_names = tuple(n for n in encoder.channel_names if n not in ("depth", "task"))
        if obs is not None and tactile_names:
            maps = encoder.tactile_maps_full(obs.frame, obs.taxel_positions_cam, obs.taxel_normals_cam, obs.contact,
                                             T_camera_wrist=obs.T_camera_wrist)
            obs_base = depth_to_bgr(obs.frame.depth_m, obs.frame.valid)
            peak = float(np.abs(maps).max()) if maps.size else 0.0
            out["tactile"] = _label(overlay_all(obs_base, maps), f"{', '.join(tactile_names)} (max |v| {peak:.3g})")
    else:
        scene = _label(scene, f"{len(cands)} candidates, none tried")
    out = {"scene": scene, **out}
    if result.task_map is not None and np.asarray(result.task_map).shape == base.shape[:2]:
        out["task"] = _label(heat_overlay(base, np.asarray(result.task_map, dtype=np.float32)), f"task map: {result.task}")
    return {k: _scale(v) for k, v in out.items()}


def attempt_views(job: dict[str, Any], result: SelectionResult, *, encoder: Any, threshold: float,
                  finished_wall_s: float | None = None) -> list[dict[str, Any]]:
    """One view per tried candidate of a finished request (one view with the frame alone when none was tried): the figures
    as JSON-safe values and, under ``"pictures"``, PNG bytes by kind."""
    request = {
        "job_id": job.get("id"), "task": result.task, "seed": job.get("seed"), "strategy": result.strategy,
        "request_outcome": result.outcome, "request_reason": result.reason, "n_candidates": result.n_candidates,
        "n_attempts": len(result.attempts), "request_timings_s": {k: round(float(v), 4) for k, v in result.timings_s.items()},
        "task_success": result.task_success, "threshold": round(float(threshold), 4),
        "finished_wall_s": time.time() if finished_wall_s is None else finished_wall_s,
    }
    views = []
    tried: list[AttemptResult | None] = list(result.attempts) or [None]  # no candidate tried: the frame alone
    for a in tried:
        d = a.to_dict() if a is not None else {}
        views.append({
            **request, "attempt_index": d.get("index"), "chosen": a is not None and a is result.chosen,
            "committed": d.get("committed"), "skipped": d.get("skipped"), "lifted": d.get("lifted"), "held": d.get("held"),
            "success_probability": d.get("success_probability"), "task_probability": d.get("task_probability"),
            "oracle_success": d.get("oracle_success"), "oracle_task_success": d.get("oracle_task_success"),
            "n_contacts": d.get("n_contacts"), "decision_ms": d.get("decision_ms"), "attempt_timings_s": d.get("timings_s", {}),
            "fallback": d.get("fallback"),
            "pictures": {k: png_bytes(v) for k, v in attempt_pictures(result, a, encoder=encoder).items()},
        })
    return views


class ViewKeeper:
    """The last ``VIEW_HISTORY`` attempt views, numbered from 1 in the order they were kept (thread-safe)."""

    def __init__(self, maxlen: int = VIEW_HISTORY) -> None:
        self._views: deque[dict[str, Any]] = deque(maxlen=maxlen)
        self._next_id = 1
        self._lock = threading.Lock()

    def keep(self, job: dict[str, Any], result: SelectionResult, *, encoder: Any, threshold: float) -> list[int]:
        views = attempt_views(job, result, encoder=encoder, threshold=threshold)
        with self._lock:
            for v in views:
                v["id"] = self._next_id
                self._next_id += 1
                self._views.append(v)
        return [v["id"] for v in views]

    def views(self, limit: int = 8, *, pictures: bool = False) -> list[dict[str, Any]]:
        """The newest ``limit`` views, newest first; without ``pictures`` only the kinds of picture each has."""
        with self._lock:
            recent = list(self._views)[-max(0, int(limit)):][::-1] if limit > 0 else []
        out = []
        for v in recent:
            kinds = sorted(v["pictures"], key=PICTURE_KINDS.index)
            out.append({**v, "pictures": dict(v["pictures"]) if pictures else kinds, "picture_kinds": kinds})
        return out


def report_picture_uri(png: bytes) -> str:
    """A PNG as a data: URI (the demo's report is one self-contained file)."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


# --------------------------------------------------------------------------------------------------------------------- routes


class _PictureCache:
    """Pictures by view id in the API process: fetched from the service once per new view, the newest few kept."""

    def __init__(self, size: int = 3 * VIEW_HISTORY) -> None:
        self._pics: OrderedDict[int, dict[str, bytes]] = OrderedDict()
        self._size = size
        self._lock = threading.Lock()

    def missing(self, ids: list[int]) -> bool:
        with self._lock:
            return any(i not in self._pics for i in ids)

    def fill(self, views: list[dict[str, Any]]) -> None:
        with self._lock:
            for v in views:
                self._pics[int(v["id"])] = dict(v["pictures"])
                self._pics.move_to_end(int(v["id"]))
            while len(self._pics) > self._size:
                self._pics.popitem(last=False)

    def get(self, view_id: int, kind: str) -> bytes | None:
        with self._lock:
            return self._pics.get(view_id, {}).get(kind)


def _public(view: dict[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in view.items() if k != "pictures"}
    out["picture_urls"] = {k: f"/live/pictures/{view['id']}/{k}.png" for k in view["picture_kinds"]}
    return out


def create_live_router(service: Any) -> APIRouter:
    """The page's routes for ``service`` (a DaemonService or RemoteService: anything with ``attempt_views``). Included by
    runtime.daemon.app under the app's own auth dependency, so the page obeys the API's token rule."""
    router = APIRouter()
    cache = _PictureCache()

    def views(limit: int) -> list[dict[str, Any]]:
        listed = service.attempt_views(limit, pictures=False)
        if cache.missing([int(v["id"]) for v in listed]):
            cache.fill(service.attempt_views(limit, pictures=True))
        return [_public(v) for v in listed]

    def current_job(status: dict[str, Any]) -> dict[str, Any] | None:
        from runtime.daemon.service import ServiceError  # here: the service module imports this one

        job = status.get("job")
        if not job:
            return None
        try:
            return dict(service.job_info(str(job["id"])))
        except ServiceError:  # the job left the history between the two reads, or the worker is going: the summary will do
            return dict(job)

    @router.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-store"})

    @router.get("/static/{name}", include_in_schema=False)
    async def static(name: str = PathParam(max_length=64)) -> FileResponse:
        if name not in STATIC_FILES:
            raise HTTPException(status_code=404, detail=f"no static file {name!r}")
        return FileResponse(STATIC_DIR / name, media_type=STATIC_FILES[name], headers={"Cache-Control": "no-store"})

    @router.get("/live/state", summary="what the live page shows: status, health, the job in flight, recent attempt views")
    async def state(request: Request) -> dict[str, Any]:
        status = service.status()
        job = await asyncio.to_thread(current_job, status)
        recent = await asyncio.to_thread(views, 8)
        return {"status": status, "health": service.health_report(), "job": job, "views": recent, "server_wall_s": time.time()}

    @router.get("/live/pictures/{view_id}/{kind}.png", include_in_schema=False)
    async def picture(view_id: int = PathParam(ge=1, le=2**62), kind: str = PathParam(max_length=16)) -> Response:
        if kind not in PICTURE_KINDS:
            raise HTTPException(status_code=404, detail=f"no picture kind {kind!r}; one of {list(PICTURE_KINDS)}")
        png = cache.get(view_id, kind)
        if png is None and any(int(v["id"]) == view_id for v in await asyncio.to_thread(service.attempt_views, VIEW_HISTORY)):
            await asyncio.to_thread(views, VIEW_HISTORY)  # a kept view not cached here yet: its pictures cross the pipe once
            png = cache.get(view_id, kind)
        if png is None:
            raise HTTPException(status_code=404, detail=f"no {kind} picture of view {view_id} (the daemon keeps the last "
                                                        f"{VIEW_HISTORY} views)")
        return Response(content=png, media_type="image/png", headers={"Cache-Control": "max-age=3600"})

    return router


__all__ = ["PICTURE_KINDS", "STATIC_DIR", "ViewKeeper", "attempt_pictures", "attempt_views", "create_live_router",
           "draw_gripper", "png_bytes", "report_picture_uri"]
