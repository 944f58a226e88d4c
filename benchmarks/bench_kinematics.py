"""Taxel poses for a batch of 1000 gripper states: the vectorised path on the Pinocchio model vs Pinocchio's own per-state
framesForwardKinematics vs a naive per-frame Python loop, measured in the same run (medians of repeats; one core).

Run: .venv/bin/python benchmarks/bench_kinematics.py
Ends with one JSON line: states_per_s, speedup_vs_naive, speedup_vs_pinocchio_loop, ...
"""

from __future__ import annotations

import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the issue asks
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from perception.kinematics import GripperKinematics, counts_to_joint_angles  # noqa: E402


def naive_taxel_poses(kin: GripperKinematics, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per state, per taxel frame: walk the chain from the frame to the root multiplying 4x4 matrices in Python."""
    joints = kin._joints
    pos = np.empty((q.shape[0], kin.n_taxels, 3))
    nrm = np.empty_like(pos)
    for b in range(q.shape[0]):
        for i in range(kin.n_taxels):
            T = kin._taxel_placement[i]
            j = int(kin._taxel_parent[i])
            while j > 0:
                jt = joints[j - 1]
                ang = q[b, jt.q_index]
                x, y, z = jt.axis
                K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
                R = np.eye(4)
                R[:3, :3] = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * (K @ K)
                T = jt.placement @ R @ T
                j = jt.parent
            pos[b, i] = T[:3, 3]
            nrm[b, i] = T[:3, 2]
    return pos, nrm


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    kin = GripperKinematics()
    rng = np.random.default_rng(0)
    batch = 1000
    q = counts_to_joint_angles(rng.integers(0, 256, size=(batch, 4)), "pinch")
    p_vec, n_vec = kin.taxel_poses(q)
    p_pin, _ = kin.taxel_poses_pinocchio(q)
    p_naive, _ = naive_taxel_poses(kin, q[:50])
    assert np.abs(p_vec - p_pin).max() < 1e-10 and np.abs(p_vec[:50] - p_naive).max() < 1e-10

    t_vec = median_time(lambda: kin.taxel_poses(q), 15)
    t_pin = median_time(lambda: kin.taxel_poses_pinocchio(q), 5)
    t_naive = median_time(lambda: naive_taxel_poses(kin, q), 3)
    figures = {
        "batch": batch,
        "taxels": kin.n_taxels,
        "vectorised_ms_median": round(t_vec * 1e3, 3),
        "pinocchio_loop_ms_median": round(t_pin * 1e3, 3),
        "naive_loop_ms_median": round(t_naive * 1e3, 3),
        "states_per_s": round(batch / t_vec),
        "speedup_vs_naive": round(t_naive / t_vec, 1),
        "speedup_vs_pinocchio_loop": round(t_pin / t_vec, 1),
        "target_states_per_s": 20000,
    }
    print(f"taxel poses for {batch} states x {kin.n_taxels} taxels (median):")
    print(f"  vectorised on the Pinocchio model  {t_vec * 1e3:8.2f} ms  ({batch / t_vec:,.0f} states/s)")
    print(f"  Pinocchio framesForwardKinematics  {t_pin * 1e3:8.2f} ms  ({t_pin / t_vec:.1f}x slower)")
    print(f"  naive per-frame Python loop        {t_naive * 1e3:8.2f} ms  ({t_naive / t_vec:.1f}x slower)")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
