"""onnxruntime (the robot-side predictor) vs torch eager, batches of 1 and 64, measured in the same run.

    .venv/bin/python benchmarks/bench_predictor.py [--channels 5 --height 120 --width 160] [--threads 2] [--repeats 200]

The default input is the encoder's default output size (120x160) with 5 channels (depth, the 3-channel normal representation,
the task channel): the largest input the shipped configurations build. Weights are random (speed does not depend on them);
batch-norm statistics are randomised so nothing folds away that would not in a trained model.

Three timings per batch size, interleaved in short blocks in a random order so that machine noise hits all of them alike:
- ``torch``: ``model(x)`` in eval mode under ``torch.inference_mode()`` (sigmoid outputs, like the exported graph);
- ``ort``: :meth:`policy.predictor.GraspPredictor.predict`, the deployed path (input checks included);
- ``ort_session``: the bare ``InferenceSession.run`` of the same file.

Ends with one JSON line: ``ort_speedup_b64`` (torch median / ort median at batch 64), ``ort_b64_ms_median``, the same for batch 1,
and the raw medians, threads and input shape.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from policy.predictor import GraspPredictor
from policy.training.export import build_metadata, export_onnx
from policy.training.model import GraspCNN, ModelConfig, ProbabilityWrapper, macs_per_sample

BLOCK = 5


def _median_ms(samples: list[float]) -> float:
    return statistics.median(samples) * 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channels", type=int, default=5)
    ap.add_argument("--height", type=int, default=120)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--threads", type=int, default=2, help="intra-op threads for both torch and onnxruntime")
    ap.add_argument("--repeats", type=int, default=200, help="timed rounds per batch size (batch 64 uses a quarter)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    cfg = ModelConfig(in_channels=args.channels, height_px=args.height, width_px=args.width, task_head=True)
    model = GraspCNN(cfg)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
    model.eval()
    wrapper = ProbabilityWrapper(model).eval()
    rng = np.random.default_rng(args.seed)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.onnx"
        export_onnx(model, path, build_metadata(model, encoder_config=None))
        pred = GraspPredictor(path, intra_op_threads=args.threads, warmup_runs=5)
        session = pred.session
        results: dict[int, dict[str, float]] = {}
        for batch in (1, 64):
            x = rng.standard_normal((batch, *cfg.input_shape)).astype(np.float32)
            xt = torch.from_numpy(x)
            with torch.inference_mode():
                ref = wrapper(xt)[0].numpy()
            got = pred.predict(x).grasp_success
            max_diff = float(np.max(np.abs(ref - got)))

            def run_torch(xt: torch.Tensor = xt) -> None:
                with torch.inference_mode():
                    wrapper(xt)

            def run_ort(x: np.ndarray = x) -> None:
                pred.predict(x)

            def run_session(x: np.ndarray = x) -> None:
                session.run(None, {"x": x})

            fns: dict[str, Callable[[], None]] = {"torch": run_torch, "ort": run_ort, "ort_session": run_session}
            samples: dict[str, list[float]] = {k: [] for k in fns}
            calls = args.repeats if batch == 1 else max(20, args.repeats // 4)
            order_rng = np.random.default_rng(args.seed + batch)
            # Blocks of BLOCK calls, in a random order each round: noise from the shared machine hits every method alike,
            # and the first call of a block (which pays for torch's OpenMP workers still spinning after a torch block, or
            # for caches the other method evicted) is not timed.
            for _ in range(max(1, calls // BLOCK)):
                for name in order_rng.permutation(list(fns)):
                    fn = fns[str(name)]
                    fn()
                    for _ in range(BLOCK):
                        t0 = time.perf_counter()
                        fn()
                        samples[str(name)].append(time.perf_counter() - t0)
            med = {k: _median_ms(v) for k, v in samples.items()}
            results[batch] = {**med, "max_abs_diff": max_diff}
            print(
                f"batch {batch:3d}: torch {med['torch']:8.3f} ms   ort {med['ort']:8.3f} ms   ort session {med['ort_session']:8.3f} ms"
                f"   speedup {med['torch'] / med['ort']:5.2f}x   per grasp {med['ort'] / batch:.4f} ms   |torch-ort| {max_diff:.1e}"
            )

    summary = {
        "input_shape": list(cfg.input_shape),
        "threads": args.threads,
        "macs_per_sample": macs_per_sample(cfg),
        "torch_b1_ms_median": round(results[1]["torch"], 4),
        "ort_b1_ms_median": round(results[1]["ort"], 4),
        "ort_session_b1_ms_median": round(results[1]["ort_session"], 4),
        "ort_speedup_b1": round(results[1]["torch"] / results[1]["ort"], 3),
        "torch_b64_ms_median": round(results[64]["torch"], 4),
        "ort_b64_ms_median": round(results[64]["ort"], 4),
        "ort_session_b64_ms_median": round(results[64]["ort_session"], 4),
        "ort_speedup_b64": round(results[64]["torch"] / results[64]["ort"], 3),
        "max_abs_diff": max(results[1]["max_abs_diff"], results[64]["max_abs_diff"]),
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
