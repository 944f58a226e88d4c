"""Dataset reader throughput vs naive readers, and vs the training step rate of the default grasp model, in the same run.

    .venv/bin/python benchmarks/bench_dataset.py [--scenes 40] [--attempts 10] [--height 480 --width 640] [--repeats 3]

Builds a dataset of ``scenes`` x ``attempts`` synthetic records at the sim camera's size: 640x480 float32 depth in 1 mm steps
with 1 mm noise (what a RealSense z16 stream gives; noise-free sim depth compresses far better and decodes ~2x faster), the
valid mask, four smooth task heat maps, no RGB; stored at the writer's default compression level 3 and, for comparison, raw
(level 0). Then times passes over every attempt (median of ``repeats``, all cases interleaved in a random order so machine
noise hits them alike):

- ``naive_npz``: the obvious format, one ``np.savez_compressed`` file per attempt holding its depth image, mask, tactile
  frame, poses and JSON metadata, read with ``np.load`` (every array touched);
- ``naive_sqlite``: this dataset read record by record, ``reader.attempt(id)`` then ``reader.observation(id)`` with the
  observation cache off (what a per-sample ``Dataset.__getitem__`` without care does);
- ``typed``: ``reader.attempts()``, typed records without images;
- ``arrays``: ``reader.arrays()``, every attempt's columnar arrays without images;
- ``batches``: ``reader.iter_batches(64)`` on a fresh reader, training batches with their depth images, grouped shuffle
  (each image decoded once per epoch): the first-epoch (cold) training feed at default settings, ``records_per_s``;
- ``batches_global``: the same with a global shuffle (each batch decodes the images of its own attempts);
- ``batches_raw``: ``batches`` on the raw (level 0) copy;
- ``batches_warm``: ``batches`` in a later epoch of the same reader (its default depth cache holds every image);
- ``model``: training steps of :class:`policy.training.model.GraspCNN` at its default size (2 channels, 120x160, batch 64, AdamW,
  forward + backward + step), in samples per second, with ``--threads`` torch threads and with 1; ``model_samples_per_s``
  and every ``feed_over_model`` use the faster of the two (2 threads win on an idle machine, 1 thread when it is shared).

The encoder (perception) that turns a record into channels is not timed here. Ends with one JSON line: ``records_per_s``
and the other rates (medians; ``*_best``: the best pass, closer to an idle machine when it is shared), ``speedup_vs_naive_npz``,
``speedup_vs_naive_sqlite``, ``model_samples_per_s``, ``feed_over_model`` (cold default feed / model rate),
``feed_over_model_warm``, ``feed_over_model_raw``, ``*_best`` ratios, ``load_avg_1m``, ``write_records_per_s``,
``bytes_per_attempt`` (level 3), ``raw_bytes_per_attempt``, ``naive_bytes_per_attempt``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from policy.dataset import DatasetReader, DatasetWriter, WriterConfig, synthetic


def _build(path: Path, raw: Path, naive: Path, *, scenes: int, attempts: int, height: int, width: int) -> tuple[float, int]:
    rng = np.random.default_rng(0)
    naive.mkdir(parents=True)
    t_ours = 0.0
    n = 0
    v, u = np.mgrid[0:height, 0:width]
    with DatasetWriter(path, WriterConfig(durable=False)) as w, DatasetWriter(raw, WriterConfig(durable=False, compression_level=0)) as w0:
        for s in range(scenes):
            sid = f"s{s:05d}"
            obs = synthetic.observation(rng, scene_id=sid, height=height, width=width, rgb=False, heatmaps=False)
            z16 = (np.round(obs.frame.depth_m * 1000.0) / 1000.0).astype(np.float32)  # 1 mm steps, as a RealSense z16 stream
            obs = dataclasses.replace(obs, frame=dataclasses.replace(obs.frame, depth_m=z16))
            smooth = {t: (np.sin(u / (20 + k) + v / 30) * 0.5 + 0.5).astype(np.float32) for k, t in enumerate(synthetic.TASKS)}
            obs = dataclasses.replace(obs, heatmaps=smooth)
            atts = [synthetic.attempt(rng, 0) for _ in range(attempts)]
            t0 = time.perf_counter()
            with w.scene(sid, seed=s):
                oid = w.add_observation(obs)
                for a in atts:
                    w.add_attempt(dataclasses.replace(a, observation_id=oid))
            t_ours += time.perf_counter() - t0
            with w0.scene(sid, seed=s):
                oid0 = w0.add_observation(obs)
                for a in atts:
                    w0.add_attempt(dataclasses.replace(a, observation_id=oid0))
            for k, a in enumerate(atts):
                f = obs.frame
                meta = {"command": a.command.to_dict(), "status_after": a.status_after.to_dict(), "labels": a.labels.task,
                        "grasp_success": a.labels.grasp_success, "K": f.intrinsics.K.tolist()}
                np.savez_compressed(
                    naive / f"{sid}_{k:03d}.npz", depth_m=f.depth_m, valid=f.valid, T_world_camera=f.T_world_camera,
                    T_world_wrist=a.T_world_wrist, padc=a.tactile.padc, delta_kpa=a.tactile.delta_kpa,
                    contact=a.tactile.contact, joints=a.joint_positions_rad, meta=np.array(json.dumps(meta)),
                )
                n += 1
    return n / t_ours, n


def _naive_npz(naive: Path) -> int:
    n = 0
    for p in sorted(naive.iterdir()):
        with np.load(p) as z:
            for k in z.files:
                _ = z[k]
            json.loads(str(z["meta"]))
        n += 1
    return n


def _naive_sqlite(path: Path) -> int:
    with DatasetReader(path, cache_observations=0, depth_cache_mb=0) as r:
        ids = r.attempt_ids()
        for i in ids:
            a = r.attempt(i)
            r.observation(a.observation_id)
    return len(ids)


def _typed(path: Path) -> int:
    with DatasetReader(path) as r:
        return sum(1 for _ in r.attempts())


def _arrays(path: Path) -> int:
    with DatasetReader(path) as r:
        return len(r.arrays())


def _epoch(r: DatasetReader, grouped: bool, seed: int) -> int:
    n = 0
    for b in r.iter_batches(64, seed=seed, group_by_observation=grouped):
        assert len(b.frames) == len(b.observation_ids) and b.frame(0).depth_m.ndim == 2
        n += len(b.attempts)
    return n


def _batches(path: Path, grouped: bool) -> int:
    with DatasetReader(path) as r:  # default caches, first (cold) epoch
        return _epoch(r, grouped, 1)


def _model_stepper() -> Callable[[int, int], int]:
    import torch

    from policy.training.model import GraspCNN, ModelConfig

    torch.manual_seed(0)
    model = GraspCNN(ModelConfig(in_channels=2, height_px=120, width_px=160))
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    x = torch.randn(64, 2, 120, 160)
    y = torch.randint(0, 2, (64,)).float()
    loss_fn = torch.nn.BCEWithLogitsLoss()

    def steps(k: int, threads: int) -> int:
        torch.set_num_threads(threads)
        for _ in range(k):
            opt.zero_grad()
            logits, _ = model(x)
            loss_fn(logits.reshape(-1), y).backward()
            opt.step()
        return 64 * k

    steps(3, 1)  # warm-up
    return steps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--attempts", type=int, default=10, help="attempts per scene")
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="torch threads for the model step")
    ap.add_argument("--model-steps", type=int, default=5, help="training steps per timed model block")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        path, raw, naive = Path(tmp) / "ds", Path(tmp) / "raw", Path(tmp) / "naive"
        write_rate, n = _build(path, raw, naive, scenes=args.scenes, attempts=args.attempts, height=args.height, width=args.width)
        ours_bytes = (path / "dataset.sqlite").stat().st_size
        raw_bytes = (raw / "dataset.sqlite").stat().st_size
        naive_bytes = sum(p.stat().st_size for p in naive.iterdir())
        warm = DatasetReader(path)  # the default 1024 MB depth cache holds every scene of the default run
        _epoch(warm, True, 0)  # the first epoch fills the cache
        model_steps = _model_stepper()
        cases: dict[str, Callable[[], int]] = {
            "naive_npz": lambda: _naive_npz(naive),
            "naive_sqlite": lambda: _naive_sqlite(path),
            "typed": lambda: _typed(path),
            "arrays": lambda: _arrays(path),
            "batches": lambda: _batches(path, True),
            "batches_global": lambda: _batches(path, False),
            "batches_raw": lambda: _batches(raw, True),
            "batches_warm": lambda: _epoch(warm, True, 1),
            "model": lambda: model_steps(args.model_steps, args.threads),
            "model_1t": lambda: model_steps(args.model_steps, 1),
        }
        rates: dict[str, list[float]] = {k: [] for k in cases}
        order = [k for _ in range(args.repeats) for k in cases]
        random.Random(0).shuffle(order)
        for k in order:
            t0 = time.perf_counter()
            got = cases[k]()
            rates[k].append(got / (time.perf_counter() - t0))
            assert k.startswith("model") or got == n, (k, got, n)
        warm.close()
        med = {k: statistics.median(v) for k, v in rates.items()}
        best = {k: max(v) for k, v in rates.items()}
    # the faster of the two thread settings is the rate to beat: with 2 threads on an idle machine, with 1 when the machine
    # is shared (oversubscribed torch threads slow down far more than the single-threaded reader does)
    model_nt, model_1t = med.pop("model"), med.pop("model_1t")
    model = max(model_nt, model_1t)
    model_best = max(best.pop("model"), best.pop("model_1t"))
    load = os.getloadavg()[0]

    print(f"dataset: {args.scenes} scenes x {args.attempts} attempts = {n} attempts, {args.width}x{args.height} depth + 4 heat maps")
    print(f"size: {ours_bytes / n / 1e3:.1f} kB/attempt at level 3, {raw_bytes / n / 1e3:.1f} raw (images stored once per scene); "
          f"naive npz {naive_bytes / n / 1e3:.1f} kB/attempt (image in every file)")
    print(f"write: {write_rate:.0f} attempts/s (scene transactions, durable=False, level 3)")
    print(f"{'reader':16s} {'attempts/s (median of ' + str(args.repeats) + ')':>28s}  {'vs naive_npz':>12s}  {'vs model':>9s}")
    for k, v in med.items():
        print(f"{k:16s} {v:28.0f}  {v / med['naive_npz']:11.1f}x  {v / model:8.1f}x")
    print(f"model training step (GraspCNN 2x120x160, batch 64): {model_nt:.0f} samples/s with {args.threads} threads, "
          f"{model_1t:.0f} with 1; the faster, {model:.0f}, is what 'vs model' divides by (best pass {model_best:.0f})")
    print(f"best of {args.repeats}: training feed {best['batches']:.0f}/s, warm {best['batches_warm']:.0f}/s, "
          f"model {model_best:.0f}/s -> feed/model {best['batches'] / model_best:.1f}x (machine load {load:.1f})")
    result = {
        "records_per_s": round(med["batches"], 1),
        "records_per_s_global_shuffle": round(med["batches_global"], 1),
        "records_per_s_raw": round(med["batches_raw"], 1),
        "records_per_s_warm": round(med["batches_warm"], 1),
        "arrays_records_per_s": round(med["arrays"], 1),
        "typed_records_per_s": round(med["typed"], 1),
        "naive_npz_records_per_s": round(med["naive_npz"], 1),
        "naive_sqlite_records_per_s": round(med["naive_sqlite"], 1),
        "speedup_vs_naive_npz": round(med["batches"] / med["naive_npz"], 2),
        "speedup_vs_naive_sqlite": round(med["batches"] / med["naive_sqlite"], 2),
        "model_samples_per_s": round(model, 1),
        "model_samples_per_s_threads": round(model_nt, 1),
        "model_samples_per_s_1thread": round(model_1t, 1),
        "feed_over_model": round(med["batches"] / model, 2),
        "feed_over_model_warm": round(med["batches_warm"] / model, 2),
        "feed_over_model_raw": round(med["batches_raw"] / model, 2),
        "records_per_s_best": round(best["batches"], 1),
        "model_samples_per_s_best": round(model_best, 1),
        "feed_over_model_best": round(best["batches"] / model_best, 2),
        "feed_over_model_warm_best": round(best["batches_warm"] / model_best, 2),
        "load_avg_1m": round(load, 2),
        "write_records_per_s": round(write_rate, 1),
        "bytes_per_attempt": round(ours_bytes / n),
        "raw_bytes_per_attempt": round(raw_bytes / n),
        "naive_bytes_per_attempt": round(naive_bytes / n),
        "attempts": n,
        "image": [args.height, args.width],
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
