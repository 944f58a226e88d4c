"""Benchmark of the perception floor: the visuotactile encoder and the antipodal grasp planner.

Encoder: one 640x480 depth frame (a box on a table, 2 % holes) with the 30 taxels of the gripper closed on the box by the
free-motion kinematics, every taxel flagged in contact (the worst case: the blobs spread over both fingers' phalanges).
For each representation, in the same run: the encoder (OpenCV, canvas around the contacts, block resampling) against a
reference that builds the tactile map on the whole image with ``scipy.ndimage`` (``maximum_filter`` with the same disk
footprint, ``gaussian_filter`` with the same kernel) and resizes it; the outputs must match. The depth path (valid-aware
resampling, inpainting, normalisation) is shared by both, so the speed-up is that of the whole encoder.

Planner: 200 candidates on the same box and on a cylinder, medians over seeds.

Ends with one JSON line: encode_ms_median (the slowest representation, normal), speedup_vs_reference (the smallest over
the tactile representations), outputs_match (all of them), plan_200_ms_median (the box), per-representation details, the
10th percentiles and the load average (the machine is shared: the medians include waiting for a CPU when it is busy).

    .venv/bin/python benchmarks/bench_perception.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hal.types import DepthFrame  # noqa: E402
from perception.crop import resample_depth  # noqa: E402
from perception.encoder import EncoderConfig, VisuotactileEncoder  # noqa: E402
from perception.inpaint import fill_holes  # noqa: E402
from perception.planner import AntipodalPlanner  # noqa: E402
from perception.projection import project_points  # noqa: E402
from perception.representations import contact_values, sample_depth  # noqa: E402
from perception.synthetic import Scene, box_on_table, cylinder_on_table, render_frame, synthetic_contacts  # noqa: E402
from perception.tactile_map import kernel_for_depth, render_tactile_map_reference  # noqa: E402

REPRESENTATIONS = ("constant", "z", "thickness", "normal")


def reference_encode(cfg: EncoderConfig, frame: DepthFrame, P: np.ndarray, N: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """The same channels, with the tactile map filtered on the whole image by scipy.ndimage and then resized."""
    enc = VisuotactileEncoder(cfg)
    d, valid, _ = enc._check_depth(frame)
    view = enc.view_for(frame, None)
    dep, known = resample_depth(view, d, valid)
    dep, _ = fill_holes(dep, known)
    depth_ch = enc._normalise_depth(dep, None)
    proj = project_points(P[contact], frame.intrinsics)
    sel = proj.in_image
    pix, z_t = proj.pixel[sel], proj.depth_m[sel]
    n = N[contact][sel]
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    intr = frame.intrinsics
    k = kernel_for_depth(tolerance_m=cfg.blur_tolerance_m, sigma_m=cfg.blur_sigma_m, depth_m=float(np.median(z_t)),
                         focal_px=0.5 * (intr.fx + intr.fy), truncate=cfg.gaussian_truncate,
                         min_radius_px=int(np.ceil(view.source_px_per_output_px - 1e-9)) // 2)
    z_c = np.zeros_like(z_t)
    if cfg.representation in ("thickness", "normal"):
        z_c, found = sample_depth(d, valid, pix, radius_px=k.radius_px)
        pix, z_t, z_c, n = pix[found], z_t[found], z_c[found], n[found]
    vals = contact_values(cfg.representation, taxel_depth_m=z_t, camera_depth_m=z_c, normals_cam=n,
                          constant_peak=cfg.constant_peak, scale_per_m=cfg.tactile_scale_per_m)
    full = render_tactile_map_reference(pix, vals, image_size=d.shape, kernel=k).astype(np.float32)
    small = cv2.resize(full, (cfg.output_width_px, cfg.output_height_px), interpolation=cv2.INTER_AREA)
    small = small.reshape(cfg.output_height_px, cfg.output_width_px, -1)
    return np.concatenate([depth_ch[None], small.transpose(2, 0, 1)], axis=0).astype(np.float32)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = ap.parse_args()
    load_start = os.getloadavg()[0]
    fast_reps, ref_reps, plan_seeds = (20, 1, 2) if args.quick else (300, 5, 15)

    box = Scene(objects=(box_on_table(0.0, 0.0, (0.06, 0.08, 0.10), yaw_rad=0.3),))
    cyl = Scene(objects=(cylinder_on_table(0.0, 0.0, 0.035, 0.12),))
    frame = render_frame(box, hole_fraction=0.02, seed=1)
    planner = AntipodalPlanner()
    best = planner.plan(frame, n_candidates=1, seed=0)[0]
    assert best.finger_count is not None
    P, N, touching = synthetic_contacts(box, best.T_world_wrist, best.finger_count, T_world_camera=frame.T_world_camera)
    contact = np.ones(len(P), dtype=bool)  # worst case: all 30 taxels in contact
    print(f"frame 640x480, {int((~frame.valid).sum())} invalid px; {len(P)} taxels, all in contact "
          f"({int(touching.sum())} touch the box in this grasp)")
    print(f"{'representation':>15} {'encoder ms':>11} {'reference ms':>13} {'speed-up':>9} {'max |diff|':>11} {'match':>6}")

    # round-robin over the representations (and the planner scenes), so that a burst of load from other processes on this
    # shared machine lands on all of them alike; medians per representation
    reps = ("none", *REPRESENTATIONS)
    encoders = {r: VisuotactileEncoder(EncoderConfig(representation=r)) for r in reps}
    fast_t: dict[str, list[float]] = {r: [] for r in reps}
    ref_t: dict[str, list[float]] = {r: [] for r in REPRESENTATIONS}
    for r in reps:  # warm-up
        encoders[r].encode(frame, P, N, contact)
    for _ in range(fast_reps):
        for r in reps:
            t0 = time.perf_counter()
            encoders[r].encode(frame, P, N, contact)
            fast_t[r].append(time.perf_counter() - t0)
    outputs = {r: encoders[r].encode(frame, P, N, contact) for r in reps}
    refs = {r: reference_encode(encoders[r].config, frame, P, N, contact) for r in REPRESENTATIONS}  # also the warm-up
    for _ in range(ref_reps):
        for r in REPRESENTATIONS:
            t0 = time.perf_counter()
            reference_encode(encoders[r].config, frame, P, N, contact)
            ref_t[r].append(time.perf_counter() - t0)

    rows: dict[str, dict[str, float | bool]] = {}
    for r in reps:
        fast = 1e3 * statistics.median(fast_t[r])
        p10 = 1e3 * float(np.percentile(fast_t[r], 10))
        if r == "none":
            rows[r] = {"encode_ms": round(fast, 3), "encode_ms_p10": round(p10, 3)}
            print(f"{r:>15} {fast:11.3f} {'-':>13} {'-':>9} {'-':>11} {'-':>6}   (p10 {p10:.3f} ms)")
            continue
        ref = 1e3 * statistics.median(ref_t[r])
        x, xr = outputs[r], refs[r]
        diff = float(np.abs(x - xr).max())
        match = bool(x.shape == xr.shape and np.allclose(x, xr, atol=1e-5, rtol=1e-5))
        rows[r] = {"encode_ms": round(fast, 3), "encode_ms_p10": round(p10, 3), "reference_ms": round(ref, 1),
                   "speedup": round(ref / fast, 1),
                   "max_abs_diff": diff, "match": match}
        print(f"{r:>15} {fast:11.3f} {ref:13.1f} {ref / fast:8.1f}x {diff:11.2e} {str(match):>6}   (p10 {p10:.3f} ms)")

    frames = {name: render_frame(scene, hole_fraction=0.02, seed=2) for name, scene in (("box", box), ("cylinder", cyl))}
    n_found = {name: len(planner.plan(f, n_candidates=200, seed=0)) for name, f in frames.items()}  # also the warm-up
    plan_t: dict[str, list[float]] = {name: [] for name in frames}
    for s in range(plan_seeds):
        for name, f in frames.items():
            t0 = time.perf_counter()
            planner.plan(f, n_candidates=200, seed=s)
            plan_t[name].append(time.perf_counter() - t0)
    plan_ms = {name: 1e3 * statistics.median(v) for name, v in plan_t.items()}
    for name in frames:
        print(f"planner, 200 candidates on the {name}: {plan_ms[name]:.1f} ms median over {plan_seeds} seeds "
              f"({n_found[name]} returned)")

    tactile = [rows[r] for r in REPRESENTATIONS]
    load = os.getloadavg()[0]
    print(f"1-minute load average: {load_start:.1f} at the start, {load:.1f} at the end, on {os.cpu_count()} CPUs "
          "(medians on a loaded shared machine include waiting for a CPU; p10 is closer to the cost itself)")
    result = {
        "encode_ms_median": rows["normal"]["encode_ms"],
        "encode_ms_p10": rows["normal"]["encode_ms_p10"],
        "encode_ms_by_representation": {r: rows[r]["encode_ms"] for r in rows},
        "speedup_vs_reference": min(float(r["speedup"]) for r in tactile),
        "speedup_by_representation": {r: rows[r]["speedup"] for r in REPRESENTATIONS},
        "outputs_match": all(bool(r["match"]) for r in tactile),
        "plan_200_ms_median": round(plan_ms["box"], 1),
        "plan_200_ms_median_cylinder": round(plan_ms["cylinder"], 1),
        "plan_200_ms_p10": round(1e3 * float(np.percentile(plan_t["box"], 10)), 1),
        "load_average_1min": [round(load_start, 2), round(load, 2)],
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
