"""`vtgrasp train`: train the grasp-success CNN on a grasp dataset (needs the training extra: torch).

    vtgrasp train --data DIR --representation none|constant|z|thickness|normal [--task] [--view full|crop] --out RUN
                  [--encoder-config FILE.json] [--size HxW] [--group-by object|family|scene] [--test-groups G1,G2]
                  [--seed 0] [--epochs 40] [--patience 6] [--batch-size 64] [--lr 0.001] [--export MODEL.onnx]
                  [--test-data DIR]

Inputs are rebuilt from the raw records with the encoder (policy.inputs); the split is by object (``--group-by``), seeded.
``--test-data DIR`` takes the test split from a second dataset instead (e.g. object families collected apart with
``vtgrasp collect --split all --objects bowl,composite``): every attempt of it is a test sample, none of its groups may occur
in ``--data``, and ``--data`` is split into training and validation only.
Progress (one line per validation point) goes to stderr; the result is one JSON object on stdout. RUN/ holds the best
checkpoint (weights.pt + checkpoint.json, rewritten whenever validation improves) and history.json.

Exit codes: 0 trained; 2 bad usage, unreadable dataset, nothing to train on.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_USAGE = 2
# the paper's four (and depth only), then pressure: each contact's kPa above its baseline (perception.representations)
REPRESENTATIONS = ("none", "constant", "z", "thickness", "normal", "pressure")


def add_encoder_arguments(p: argparse.ArgumentParser, *, single: bool = True) -> None:
    """The encoder options shared by `train` and `experiment`."""
    if single:
        p.add_argument("--representation", required=True, choices=REPRESENTATIONS, help="tactile representation")
        p.add_argument("--task", action="store_true", help="add the task channel (and train the task-success head)")
        p.add_argument("--view", choices=("full", "crop"), default="full", help="whole frame or grasp-centred crop")
    p.add_argument("--encoder-config", metavar="FILE", help="JSON encoder config to start from (the flags override it)")
    p.add_argument("--size", metavar="HxW", help="network input size in pixels, e.g. 60x80 (default: the encoder's)")


def add_training_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, metavar="DIR", help="grasp dataset directory")
    p.add_argument("--group-by", choices=("object", "family", "scene"), default="object",
                   help="split unit: no object (family, scene) in more than one of train / validation / test")
    p.add_argument("--test-groups", metavar="G1,G2", help="hold these groups out for the test (e.g. family:mug,family:box)")
    p.add_argument("--test-data", metavar="DIR",
                   help="a second dataset that is the whole test split (e.g. held-out object families); its groups must not "
                        "occur in --data (then --test-groups and --test-fraction do not apply)")
    p.add_argument("--task-filter", metavar="TASK", help="use only attempts aimed at this task")
    p.add_argument("--task-map-model", metavar="MODEL.onnx", help="the task-map model of --task-maps predicted "
                   "(default: the shipped models/vtgrasp-taskmap.onnx)")
    p.add_argument("--max-attempts", type=int, help="use at most this many attempts (first ones by id)")
    p.add_argument("--seed", type=int, default=0, help="split, initialisation and batch order")
    p.add_argument("--epochs", type=int, default=40, help="maximum epochs (early stopping usually ends sooner)")
    p.add_argument("--patience", type=int, default=6, help="epochs without validation improvement before stopping")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3, help="learning rate (AdamW)")
    p.add_argument("--evals-per-epoch", type=int, default=1, help="validation points per epoch (error-vs-steps curve)")
    p.add_argument("--val-fraction", type=float, default=0.15)
    p.add_argument("--test-fraction", type=float, default=0.15)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1: robust on a busy shared machine)")
    p.add_argument("--model", metavar="JSON", help='architecture overrides, e.g. \'{"widths": [16, 32], "hidden": 32}\'')


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the grasp-success CNN on a grasp dataset")
    add_training_arguments(p)
    add_encoder_arguments(p)
    p.add_argument("--out", required=True, metavar="RUN", help="run directory (checkpoint, history)")
    p.add_argument("--export", metavar="MODEL.onnx", help="also export the best checkpoint to this ONNX file")
    p.add_argument("--task-maps", choices=("ground_truth", "predicted"), default="ground_truth",
                   help="with --task: what fills the task channel, the ground-truth maps stored with the data or the "
                        "task-map model's prediction on each stored depth frame (what a robot has; --task-map-model)")
    p.set_defaults(func=_train)


def parse_size(text: str) -> tuple[int, int]:
    from hal.errors import ConfigError

    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise ConfigError("size", f"expected HxW such as 60x80, got {text!r}") from exc
    return h, w


def encoder_config_from_args(args: argparse.Namespace, **overrides: Any) -> Any:
    """The EncoderConfig the flags describe: ``--encoder-config`` as the base, then ``--size`` and ``overrides``."""
    from hal.errors import ConfigError
    from perception.encoder import EncoderConfig

    base: dict[str, Any] = {}
    if getattr(args, "encoder_config", None):
        try:
            base = json.loads(Path(args.encoder_config).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError("encoder_config", f"cannot read {args.encoder_config}: {exc}") from exc
    if getattr(args, "size", None):
        h, w = parse_size(args.size)
        base.update(output_height_px=h, output_width_px=w)
    base.update(overrides)
    return EncoderConfig.from_dict(base)


def train_config_from_args(args: argparse.Namespace) -> Any:
    from hal.errors import ConfigError
    from policy.training.train import TrainConfig

    model: dict[str, Any] = {}
    if getattr(args, "model", None):
        try:
            model = json.loads(args.model)
        except json.JSONDecodeError as exc:
            raise ConfigError("model", f"not valid JSON: {exc}") from exc
    return TrainConfig(
        seed=args.seed, max_epochs=args.epochs, patience_epochs=args.patience, batch_size=args.batch_size,
        learning_rate=args.lr, evals_per_epoch=args.evals_per_epoch, val_fraction=args.val_fraction,
        test_fraction=args.test_fraction, threads=args.threads, model=model,
    )


def progress_printer(prefix: str = "", *, total_epochs: float | None = None) -> Any:
    """The training loop's progress callback: a tqdm bar over ``total_epochs`` on a terminal, plain lines otherwise."""
    from runtime.commands._progress import EpochBar

    return EpochBar(prefix, total_epochs=total_epochs)


def cli_record(args: argparse.Namespace) -> dict[str, Any]:
    """The command's arguments as JSON-safe values, for the lineage (so a model says how it was made)."""
    return {k: v for k, v in sorted(vars(args).items()) if k not in ("func",) and not callable(v)}


def task_map_source_from_args(args: argparse.Namespace) -> Any:
    """The task-map model of ``--task-maps predicted`` (``--task-map-model``, else the shipped one). Raises
    :class:`policy.taskmap.TaskMapModelError` (a ConfigError) for a missing, corrupt or mismatched file."""
    from policy.taskmap import OnnxTaskMapSource
    from runtime.daemon.config import DEFAULT_TASKMAP_PATH

    return OnnxTaskMapSource(getattr(args, "task_map_model", None) or DEFAULT_TASKMAP_PATH)


def load_with_test_data(args: argparse.Namespace, enc: Any, *, task_maps: Any = None) -> tuple[Any, list[str] | None]:
    """``--data`` encoded with ``enc`` (a :class:`policy.inputs.TrainingData`) and the test groups: those of ``--test-data``
    (whose samples are appended) or ``--test-groups``, else None (the split picks them by ``--test-fraction``). A task
    channel is filled by ``task_maps`` (a task-map source) when given, else from the stored ground truth, both datasets
    alike. Raises DatasetError for an unreadable dataset, ConfigError when the two datasets share a group."""
    from hal.errors import ConfigError
    from policy.inputs import concat_training_data, load_training_data

    test_data = getattr(args, "test_data", None)
    if test_data and getattr(args, "test_groups", None):
        raise ConfigError("test_groups", "give --test-data or --test-groups, not both")
    maps = task_maps if enc.task_channel else None
    data = load_training_data(args.data, enc, group_by=args.group_by, task=args.task_filter, max_attempts=args.max_attempts,
                              task_maps=maps)
    if not test_data:
        return data, ([g for g in args.test_groups.split(",") if g] if args.test_groups else None)
    held = load_training_data(test_data, enc, group_by=args.group_by, task=args.task_filter, max_attempts=args.max_attempts,
                              task_maps=maps)
    test_groups = sorted(set(held.groups.astype(str).tolist()))
    shared = sorted(set(test_groups) & set(data.groups.astype(str).tolist()))
    if shared:
        raise ConfigError("test_data", f"{len(shared)} {args.group_by} group(s) are in both --data and --test-data: "
                                       f"{', '.join(shared[:5])}", hint="collect the test data from other objects or families")
    return concat_training_data(data, held), test_groups


def _train(args: argparse.Namespace) -> int:
    from policy.dataset import DatasetError
    from policy.metrics import json_safe
    from policy.training.train import train_model

    enc = encoder_config_from_args(args, representation=args.representation, view=args.view, task_channel=bool(args.task))
    if args.task_maps == "predicted" and not enc.task_channel:
        print("error: --task-maps predicted fills the task channel, and this encoder has none: add --task", file=sys.stderr)
        return EXIT_USAGE
    cfg = train_config_from_args(args)
    print(f"encoding {args.data} with {enc.representation}/{enc.view}, task channel {enc.task_channel}, "
          f"input {enc.output_height_px}x{enc.output_width_px}", file=sys.stderr, flush=True)
    maps = task_map_source_from_args(args) if args.task_maps == "predicted" else None
    try:
        data, test_groups = load_with_test_data(args, enc, task_maps=maps)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    data.source = {**data.source, "command": "train", "cli": cli_record(args)}
    print(f"{len(data)} attempts ({int(data.y.sum())} successes) in {len(set(data.groups.tolist()))} groups; "
          f"skipped {sum(data.source['skipped'].values())}", file=sys.stderr, flush=True)
    bar = progress_printer(total_epochs=cfg.max_epochs)
    result = train_model(data, config=cfg, out_dir=args.out, test_groups=test_groups, progress=bar)
    bar.close()
    training = result.metadata["training"]
    out: dict[str, Any] = {
        "run": str(Path(args.out)),
        "checkpoint": str(Path(args.out) / "checkpoint.json"),
        "encoder_config": enc.to_dict(),
        "channels": list(data.channel_names),
        "data": training["data"],
        "split": {k: {kk: vv for kk, vv in v.items() if kk != "group_ids"} for k, v in training["split"].items() if k != "rule"},
        "epochs_run": training["epochs_run"],
        "best_epoch": training["best_epoch"],
        "stopped_early": training["stopped_early"],
        "wall_s": training["wall_s"],
        "val": training["val_metrics"],
        "test": training["test_metrics"],
    }
    if args.export:
        from policy.training.export import export_checkpoint

        meta = export_checkpoint(args.out, args.export)
        out["exported"] = {"path": args.export, "graph_sha256": meta["graph_sha256"]}
    print(json.dumps(json_safe(out)))
    return EXIT_OK
