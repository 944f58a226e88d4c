"""`vtgrasp evaluate`: score an exported model on a grasp dataset (onnxruntime only: works on a robot-side install).

    vtgrasp evaluate --model MODEL.onnx --data DIR [--split all|test] [--out DIR | --plot FILE.svg] [--threshold P]

The inputs are rebuilt from the raw records with the encoder config stored in the model, so they are what the model was
trained on. ``--split test`` keeps only the groups (objects, families) the model's training run held out for its test;
``all`` (the default) uses every labelled attempt, for a dataset the model has never seen.

Prints one JSON object: ``error_rate``, ``balanced_accuracy``, ``roc_auc``, ``calibration_error``, ``n`` and the rest of
:func:`policy.metrics.classification_metrics`, ``per_task`` (grasp and task-success metrics per task), ``task_success``
when the model has a task head, and ``plot``: where the SVG of the training run's validation error against training steps
(the paper's Fig. 6, with this evaluation's error as a reference line) was written, or null. The plot is written only
where asked: ``--plot FILE.svg``, or ``--out DIR`` (as DIR/error_vs_steps.svg); without either, nothing is written.

Exit codes: 0 evaluated; 2 unreadable model or dataset, nothing to evaluate, bad usage.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_USAGE = 2
PLOT_NAME = "error_vs_steps.svg"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score an exported ONNX model on a grasp dataset; prints JSON metrics")
    p.add_argument("--model", required=True, metavar="MODEL.onnx", help="exported model (vtgrasp export)")
    p.add_argument("--data", required=True, metavar="DIR", help="grasp dataset directory")
    p.add_argument("--split", choices=("all", "test"), default="all",
                   help="all attempts, or only the groups the model's training run held out for its test")
    p.add_argument("--out", metavar="DIR", default=None, help="write the error-vs-steps plot as DIR/error_vs_steps.svg")
    p.add_argument("--plot", metavar="FILE.svg", default=None,
                   help="write the error-vs-steps plot to this file (default: none, or DIR/error_vs_steps.svg with --out)")
    p.add_argument("--threshold", type=float, help="decision threshold (default: the model's, 0.5)")
    p.add_argument("--max-attempts", type=int, help="evaluate at most this many attempts")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads")
    p.add_argument("--batch-size", type=int, default=256)
    p.set_defaults(func=_evaluate)


def training_curve(metadata: dict[str, Any]) -> list[tuple[float, float]]:
    history = (metadata.get("training") or {}).get("history") or []
    return [(float(h["step"]), float(h["val_error_rate"])) for h in history if h.get("val_error_rate") is not None]


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from hal.errors import ConfigError
    from perception.encoder import EncoderConfig
    from policy.dataset import DatasetError
    from policy.inputs import load_training_data
    from policy.metrics import evaluate_predictions, json_safe, write_error_plot
    from policy.predictor import GraspPredictor

    pred = GraspPredictor(args.model, intra_op_threads=args.threads, max_batch=args.batch_size)
    meta = pred.metadata
    if pred.encoder_config is None:
        raise ConfigError("model", f"{args.model} records no encoder config, so its inputs cannot be rebuilt from a dataset")
    enc = EncoderConfig.from_dict(pred.encoder_config)
    source = ((meta.get("training") or {}).get("data") or {}).get("source") or {}
    group_by = str(source.get("group_by", "object"))
    try:
        data = load_training_data(args.data, enc, group_by=group_by, max_attempts=args.max_attempts)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.split == "test":
        held = ((meta.get("training") or {}).get("split") or {}).get("test", {}).get("group_ids") or []
        if not held:
            raise ConfigError("split", "the model records no test groups (trained without a test split?)")
        data = data.subset(np.flatnonzero(np.isin(data.groups.astype(str), np.asarray(held, dtype=str))))
        if len(data) == 0:
            raise ConfigError("split", f"none of the model's {len(held)} test groups ({group_by}) is in {args.data}")
    out = pred.predict(data.X)
    threshold = pred.threshold if args.threshold is None else float(args.threshold)
    metrics = evaluate_predictions(
        data.y, out.grasp_success, tasks=data.tasks, task_y=data.task_y if out.task_success is not None else None,
        task_p=out.task_success, threshold=threshold,
    )
    result: dict[str, Any] = {
        **metrics,
        "model": str(args.model),
        "data": str(args.data),
        "split": args.split,
        "group_by": group_by,
        "groups": int(np.unique(data.groups.astype(str)).size),
        "skipped": data.source.get("skipped", {}),
        "corrupt_records": data.source.get("corrupt", 0),
    }
    curve = training_curve(meta)
    plot = Path(args.plot) if args.plot else (Path(args.out) / PLOT_NAME if args.out else None)
    if plot is None:
        result["plot"] = None
    elif curve:
        last = curve[-1][0]
        curves = {"validation error (training run)": curve,
                  f"this evaluation ({args.split})": [(0.0, metrics["error_rate"]), (last, metrics["error_rate"])]}
        result["plot"] = str(write_error_plot(plot, curves, title=f"{Path(args.model).name}: error vs training steps"))
    else:
        result["plot"] = None
        print("note: the model carries no training history; no plot written", file=sys.stderr)
    print(json.dumps(json_safe(result)))
    return EXIT_OK
