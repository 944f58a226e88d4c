"""Pictures for docs/objects.md: the four loadable objects of tests/data/objects at fixed poses, RGB, depth and the four task
maps of the simulated D435 (no noise).

    .venv/bin/python docs/objects/make_pictures.py
"""

import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
OUT = REPO / "docs" / "objects"
from hal.geometry import make_pose, rot_z  # noqa: E402
from hal.sim.camera import SimDepthCamera  # noqa: E402
from hal.sim.config import SimCameraConfig, SimWorldConfig  # noqa: E402
from hal.sim.mesh_objects import FileObjectLibrary  # noqa: E402
from hal.sim.world import SimWorld  # noqa: E402
from hal.tasks import TASKS  # noqa: E402

lib = FileObjectLibrary(REPO / "tests" / "data" / "objects", split="all")
by = {o.source.split("/")[-1]: o for o in lib.objects}
w = SimWorld(SimWorldConfig(), library=lib)
place = [("mug.obj", 0.45, -0.1, 2.2), ("bottle.obj", 0.55, 0.1, 0.0), ("can.urdf", 0.42, 0.12, 0.0), ("box_mm.stl", 0.58, -0.1, 0.6)]
w.reset(1, objects=[(by[n], make_pose(rot_z(a), (x, y, 0.0))) for n, x, y, a in place])
cam = SimDepthCamera(SimCameraConfig(noise="none"), world=w)
cam.connect()
f = cam.capture()
bgr = f.rgb[..., ::-1].copy()
obj = cam.object_mask() >= 0
ys, xs = np.nonzero(obj)
y0, y1, x0, x1 = max(0, ys.min() - 20), min(480, ys.max() + 20), max(0, xs.min() - 20), min(640, xs.max() + 20)
tiles = [bgr]
for t in TASKS:
    m = cam.task_map(t)
    heat = cv2.applyColorMap((255 * m).astype(np.uint8), cv2.COLORMAP_JET)
    over = bgr.copy()
    over[obj] = (0.35 * bgr[obj] + 0.65 * heat[obj]).astype(np.uint8)
    tiles.append(over)
crops = []
for name, im in zip(["rgb", *TASKS], tiles, strict=True):
    c = np.ascontiguousarray(im[y0:y1, x0:x1])
    cv2.putText(c, name, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
    crops.append(c)
row1 = np.concatenate(crops[:3], axis=1)
row2 = np.concatenate([*crops[3:], np.zeros_like(crops[0])], axis=1)
cv2.imwrite(str(OUT / "task_maps.png"), np.concatenate([row1, row2], axis=0))
d = f.depth_m
v = f.valid
lo, hi = np.percentile(d[v], 1), np.percentile(d[v], 99)
dep = cv2.applyColorMap((255 * (1 - np.clip((d - lo) / (hi - lo), 0, 1))).astype(np.uint8), cv2.COLORMAP_TURBO)
dep[~v] = 0
cv2.imwrite(str(OUT / "depth.png"), np.ascontiguousarray(dep[y0:y1, x0:x1]))
print(f"wrote {OUT}/task_maps.png and depth.png")  # noqa: T201 - a script
