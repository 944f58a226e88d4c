"""Speed of the SAPIEN stand-ins: time per grasp trial against real-time execution of the same motions.

Measured in one run on this machine:

- a full trial's motions (approach 10 cm at 0.1 m/s, close in pinch mode, read the taxels, lift 50 cm at 0.25 m/s and hold
  0.5 s): wall time and CPU time per trial, against the simulated duration of those motions, which is what executing them in
  real time takes (the paper's Gazebo collection was bound by real-time gripper motion);
- the scene reset (new seed, objects dropped and settled) and the one depth frame per scene, reported apart;
- physics steps per second of the trial loop (with the device controllers) and of bare ``scene.step()`` on the same scene;
- render time per 640x480 frame (depth + colour + segmentation), and the one-off first render of the process.

Ends by printing one JSON line with ``trial_wall_s_median`` and ``speedup_vs_realtime`` (and the other numbers).
Usage: ``.venv/bin/python benchmarks/bench_sim.py [--trials N]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

MOTIONS = ("approach", "close", "read", "lift")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--frames", type=int, default=10)
    args = parser.parse_args()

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
        steps_per_s.append(r.physics_steps / motion_wall)
        success.append(r.success)
        valid.append(r.valid)
        taxels.append(r.taxels_in_contact)

    # bare physics on a grasp in progress, same scene, for comparison with the loop's rate
    w = rig.world
    run_scripted_trial(rig, 3, render=False, lift_m=0.0)
    t0 = time.perf_counter()
    n_bare = 1000
    for _ in range(n_bare):
        w.scene.step()
    bare_steps_per_s = n_bare / (time.perf_counter() - t0)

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
    print(f"  real-time execution of the same motions: median {med(realtime):.2f} s  ->  {med(speedups):.1f}x faster than real time "
          f"in wall time (min {min(speedups):.1f}x, max {max(speedups):.1f}x), {med(cpu_speedups):.1f}x in CPU time")
    print(f"  per trial with reset and one render: wall median {med(totals):.3f} s "
          f"(reset {med(resets):.3f} s, render {med(renders):.3f} s)")
    print(f"physics steps per second: trial loop with controllers {med(steps_per_s):.0f}, bare scene.step() {bare_steps_per_s:.0f} "
          f"(ratio {med(steps_per_s) / bare_steps_per_s:.2f}); real time is {1.0 / w.dt:.0f} steps per second")
    print(f"render 640x480 depth+colour+segmentation: median {med(frame_ms):.1f} ms per frame; "
          f"first render of the process {first_render_s:.2f} s; rig setup {setup_s:.2f} s")
    print(json.dumps({
        "trial_wall_s_median": round(med(walls), 4),
        "trial_cpu_s_median": round(med(cpus), 4),
        "realtime_s_median": round(med(realtime), 3),
        "speedup_vs_realtime": round(med(speedups), 2),
        "speedup_vs_realtime_cpu": round(med(cpu_speedups), 2),
        "trial_with_reset_and_render_wall_s_median": round(med(totals), 4),
        "reset_s_median": round(med(resets), 4),
        "physics_steps_per_s": round(med(steps_per_s)),
        "bare_physics_steps_per_s": round(bare_steps_per_s),
        "render_ms_median": round(med(frame_ms), 2),
        "first_render_s": round(first_render_s, 2),
        "success_rate": round(sum(success) / len(success), 3),
        "valid_rate": round(sum(valid) / len(valid), 3),
        "trials": args.trials,
    }))


if __name__ == "__main__":
    main()
