"""Speed of the SAPIEN stand-ins: time per grasp trial against real-time execution of the same motions.

Measured in one run on this machine:

- a full trial's motions (approach 10 cm at 0.1 m/s, close in pinch mode, read the taxels, lift 50 cm at 0.25 m/s and hold
  0.5 s): wall time and CPU time per trial, against the simulated duration of those motions, which is what executing them in
  real time takes (the paper's Gazebo collection was bound by real-time gripper motion);
- the scene reset (new seed, objects dropped and settled) and the one depth frame per scene, reported apart;
- physics steps per second of the trial loop (with the device controllers) and of bare ``scene.step()`` lifting a held
  object with only the wrist target updated;
- render time per 640x480 frame (depth + colour + segmentation), and the one-off first render of the process.

Ends by printing one JSON line with ``trial_wall_s_median`` and ``speedup_vs_realtime`` (and the other numbers).
``speedup_vs_realtime`` is the real-time duration of the motions over the CPU time this process spent on them (the issue's
target is stated in CPU time, and on a shared machine wall time also measures everyone else's load);
``speedup_vs_realtime_wall`` is the same over wall time, printed with the load average it was measured under.
Usage: ``.venv/bin/python benchmarks/bench_sim.py [--trials N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

MOTIONS = ("approach", "close", "read", "lift")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--frames", type=int, default=10)
    args = parser.parse_args()

    import numpy as np

    from hal.geometry import matrix_to_quat_wxyz
    from hal.sim.trial import SimRig, run_scripted_trial

    t0 = time.perf_counter()
    rig = SimRig(camera=True).connect()
    setup_s = time.perf_counter() - t0
    cam = rig.camera
    assert cam is not None
    t0 = time.perf_counter()
    cam.capture()
    first_render_s = time.perf_counter() - t0
    run_scripted_trial(rig, 10_000, render=False)  # warm-up: activation and the mode change happen once per rig

    walls, cpus, realtime, resets, renders, totals, steps_per_s, success, valid, taxels = [], [], [], [], [], [], [], [], [], []
    lift_rates: list[float] = []
    for seed in range(args.trials):
        r = run_scripted_trial(rig, seed, render=True)
        motion_wall = sum(r.timings_s[k] for k in MOTIONS)
        # simulated seconds of the motions = the real-time duration of the same motions on a robot
        motion_sim = sum(r.sim_timings_s[k] for k in MOTIONS)
        walls.append(motion_wall)
        cpus.append(sum(r.cpu_timings_s[k] for k in MOTIONS))
        realtime.append(motion_sim)
        resets.append(r.timings_s["reset"])
        renders.append(r.timings_s.get("render", 0.0))
        totals.append(r.wall_s)
        steps_per_s.append(r.physics_steps / sum(r.cpu_timings_s[k] for k in MOTIONS))
        lift_rates.append(r.sim_timings_s["lift"] / rig.world.dt / r.cpu_timings_s["lift"])
        success.append(r.success)
        valid.append(r.valid)
        taxels.append(r.taxels_in_contact)

    # bare physics of the same motion: a held object lifted 50 cm, the wrist target moved every 4 steps and nothing else
    # (no gripper controller, no taxels, no health checks), for comparison with the trial loop's rate
    w = rig.world
    run_scripted_trial(rig, 3, render=False, lift_m=0.0)
    hand = w.hand
    assert hand is not None
    T = hand.wrist_pose()
    n_bare = 1000
    sapien = w.sapien
    q = sapien.Pose(T[:3, 3].astype(np.float32), matrix_to_quat_wxyz(T[:3, :3]).astype(np.float32)).q
    v = np.array([0.0, 0.0, 0.5 / (n_bare * w.dt)], dtype=np.float32)
    c0 = time.process_time()
    for i in range(n_bare):
        if i % 4 == 0:
            T[2, 3] += 4 * 0.5 / n_bare
            hand.drive.set_drive_target(sapien.Pose(T[:3, 3].astype(np.float32), q))
            hand.drive.set_drive_velocity_target(v, np.zeros(3, dtype=np.float32))
        w.scene.step()
    bare_steps_per_cpu_s = n_bare / (time.process_time() - c0)

    frame_ms = []
    for _ in range(args.frames):
        t0 = time.perf_counter()
        cam.capture()
        frame_ms.append(1000.0 * (time.perf_counter() - t0))

    med = statistics.median
    speedups = [s / wl for s, wl in zip(realtime, walls, strict=True)]
    print(f"trials: {args.trials} scripted pinch grasps (largest object of each seed's scene); "
          f"success {sum(success)}/{len(success)}, valid {sum(valid)}/{len(valid)}, median taxels in contact {med(taxels)}")
    print(f"trial motions (approach, close, read, lift + hold): wall median {med(walls):.3f} s, CPU median {med(cpus):.3f} s")
    cpu_speedups = [s / c for s, c in zip(realtime, cpus, strict=True)]
    print(f"  real-time execution of the same motions: median {med(realtime):.2f} s  ->  {med(cpu_speedups):.1f}x faster than "
          f"real time in CPU time (min {min(cpu_speedups):.1f}x), {med(speedups):.1f}x in wall time (min {min(speedups):.1f}x; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    print(f"  per trial with reset and one render: wall median {med(totals):.3f} s "
          f"(reset {med(resets):.3f} s, render {med(renders):.3f} s)")
    print(f"physics steps per CPU second: whole trial loop {med(steps_per_s):.0f}; lifting a held object: trial loop with all "
          f"controllers {med(lift_rates):.0f} vs bare scene.step() {bare_steps_per_cpu_s:.0f} (ratio "
          f"{med(lift_rates) / bare_steps_per_cpu_s:.2f}); real time is {1.0 / w.dt:.0f} steps per second")
    print(f"render 640x480 depth+colour+segmentation: median {med(frame_ms):.1f} ms per frame; "
          f"first render of the process {first_render_s:.2f} s; rig setup {setup_s:.2f} s")
    print(json.dumps({
        "trial_wall_s_median": round(med(walls), 4),
        "trial_cpu_s_median": round(med(cpus), 4),
        "realtime_s_median": round(med(realtime), 3),
        "speedup_vs_realtime": round(med(cpu_speedups), 2),  # real-time duration / CPU time of the trial's motions
        "speedup_vs_realtime_wall": round(med(speedups), 2),  # the same against wall time (shared, oversubscribed machine)
        "load_average_1min": round(os.getloadavg()[0], 2),
        "trial_with_reset_and_render_wall_s_median": round(med(totals), 4),
        "reset_s_median": round(med(resets), 4),
        "physics_steps_per_cpu_s": round(med(steps_per_s)),
        "lift_steps_per_cpu_s": round(med(lift_rates)),
        "bare_lift_steps_per_cpu_s": round(bare_steps_per_cpu_s),
        "render_ms_median": round(med(frame_ms), 2),
        "first_render_s": round(first_render_s, 2),
        "success_rate": round(sum(success) / len(success), 3),
        "valid_rate": round(sum(valid) / len(valid), 3),
        "trials": args.trials,
    }))


if __name__ == "__main__":
    main()
