"""`vtgrasp taskmap`: train, export and evaluate the task-map model (per-pixel task compatibility from the depth image).

    vtgrasp taskmap train --out RUN [--scenes 1000] [--seed 100000] [--val-scenes 100] [--val-seed 200000] [--rgb]
                          [--height | --no-height] [--zoom LO,HI] [--relief LO,HI] [--epochs 12] [--max-minutes 12] [--threads 2]
    vtgrasp taskmap export --checkpoint RUN --out MODEL.onnx [--eval-scenes 100] [--eval-seed 300000]
    vtgrasp taskmap evaluate --model MODEL.onnx --scenes N --seed S [--split test|train|all] [--families F1,F2]
                             [--threads 1] [--pictures DIR] [--json]

``train`` renders fresh sim scenes of the training split (families mug, bottle, box, can, tool, convex without their
held-out shapes; bowl and composite never) into RUN/data/ in chunks of 50 (a rerun reuses the chunks already there), then
trains (torch) and writes RUN/weights.pt + RUN/checkpoint.json. Validation scenes are other seeds of the same split.
``export`` writes the ONNX file with its metadata and, with ``--eval-scenes``, first scores it on fresh held-out scenes and
stores those metrics in the metadata. ``evaluate`` renders fresh scenes (``--split test``: held-out shapes of the training
families and every shape of the held-out families; ``--families`` narrows the families, e.g. ``bowl,composite`` for the
held-out families alone) and prints one JSON object: ``scenes``, per task ``auc`` and ``iou`` (``tasks.<task>`` and
``<task>_auc`` / ``<task>_iou``; both null where the scenes hold no compatible pixel, ``predicted_fraction`` says
what the model claimed there), ``mean_auc``, ``min_iou``, ``ms_median`` (one 640x480 frame through onnxruntime on
``--threads`` threads: input preparation, inference, one map resized to the frame). ``--pictures DIR`` writes predicted
and true maps over the image of the first scenes (PNG). Evaluation needs the sim extra, not torch.

Exit codes: 0 done; 2 bad usage or an unusable model file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_USAGE = 2
CHUNK = 50
INPUT_HW = (240, 320)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("taskmap", help="train, export and evaluate the task-map model (per-pixel task compatibility)")
    s = p.add_subparsers(dest="taskmap_command", metavar="ACTION", required=True)

    t = s.add_parser("train", help="render training scenes in sim and train the task-map network (torch)")
    t.add_argument("--out", required=True, metavar="RUN", help="run directory (data chunks, checkpoint)")
    t.add_argument("--scenes", type=int, default=1000, help="training scenes")
    t.add_argument("--seed", type=int, default=100000, help="first training scene seed")
    t.add_argument("--seed-ranges", metavar="START:COUNT,...",
                   help="training scenes as seed ranges instead of --seed/--scenes (e.g. 100000:300,100500:250)")
    t.add_argument("--val-scenes", type=int, default=100)
    t.add_argument("--val-seed", type=int, default=200000)
    t.add_argument("--rgb", action="store_true", help="also feed colour (default: depth only, as any depth camera gives)")
    t.add_argument("--height", action=argparse.BooleanOptionalAction, default=None,
                   help="feed the height above the table (fit to the depth with the camera intrinsics) as an input channel "
                   "(default: the config's)")
    t.add_argument("--epochs", type=int, default=12)
    t.add_argument("--max-minutes", type=float, default=12.0, help="training wall-clock budget")
    t.add_argument("--threads", type=int, default=2, help="torch threads")
    t.add_argument("--train-seed", type=int, default=0, help="initialisation, crops and batch order")
    t.add_argument("--widths", metavar="W4,W8", help="channels at 1/4 and 1/8 of the input (default: TaskMapNetConfig's)")
    t.add_argument("--dilations", metavar="D1,D2,...", help="the context convolutions' dilations at 1/8 (default: the config's)")
    t.add_argument("--zoom", metavar="LO,HI", help="shape augmentation: crops cut from regions LO-HI times their size "
                   "(objects look 1/zoom as wide; default: the config's)")
    t.add_argument("--relief", metavar="LO,HI", help="shape augmentation: the depth relief scaled by LO-HI (default: the config's)")
    t.set_defaults(func=_train)

    e = s.add_parser("export", help="export a trained run to ONNX with its metadata (and held-out metrics)")
    e.add_argument("--checkpoint", required=True, metavar="RUN")
    e.add_argument("--out", required=True, metavar="MODEL.onnx")
    e.add_argument("--eval-scenes", type=int, default=0, help="score on this many fresh held-out scenes first (0: none)")
    e.add_argument("--eval-seed", type=int, default=300000)
    e.add_argument("--metrics", metavar="EVAL.json", action="append", default=[],
                   help="store this `taskmap evaluate --json` output in the metadata (it must be of this very graph); repeatable")
    e.set_defaults(func=_export)

    v = s.add_parser("evaluate", help="score a task-map model against the sim's ground truth; prints JSON")
    v.add_argument("--model", required=True, metavar="MODEL.onnx")
    v.add_argument("--scenes", type=int, default=100)
    v.add_argument("--seed", type=int, default=300000, help="first scene seed")
    v.add_argument("--split", choices=("test", "train", "all"), default="test")
    v.add_argument("--families", metavar="F1,F2", help="only these object families (e.g. bowl,composite)")
    v.add_argument("--threads", type=int, default=1, help="onnxruntime threads (the robot's: 1)")
    v.add_argument("--pictures", metavar="DIR", help="write predicted vs true maps of the first scenes as PNG here")
    v.add_argument("--n-pictures", type=int, default=4)
    v.add_argument("--json", action="store_true", help="only the JSON object on stdout (progress goes to stderr anyway)")
    v.set_defaults(func=_evaluate)


def _positive(name: str, v: int, low: int = 1) -> None:
    from hal.errors import ConfigError

    if v < low:
        raise ConfigError(name, f"must be >= {low}, got {v}")


def _ranges(text: str) -> list[tuple[int, int]]:
    from hal.errors import ConfigError

    try:
        out = [(int(a), int(b)) for a, b in (item.split(":") for item in text.split(",") if item)]
    except ValueError as exc:
        raise ConfigError("seed_ranges", f"expected START:COUNT,..., got {text!r}") from exc
    if not out or any(n < 1 for _, n in out):
        raise ConfigError("seed_ranges", f"every range needs a COUNT >= 1, got {text!r}")
    return out


def _concat(parts: list[Any]) -> Any:
    import numpy as np

    from policy.training.scenes import TaskMapData

    rgb = parts[0].rgb is not None
    camera = all(p.camera is not None for p in parts)  # chunks rendered before the intrinsics were kept have none
    return TaskMapData(depth=np.concatenate([p.depth for p in parts]), valid=np.concatenate([p.valid for p in parts]),
                       rgb=np.concatenate([p.rgb for p in parts]) if rgb else None,
                       target=np.concatenate([p.target for p in parts]), seeds=np.concatenate([p.seeds for p in parts]),
                       camera=np.concatenate([p.camera for p in parts]) if camera else None)


def _chunks(data_dir: Path, prefix: str, seed0: int, n: int, spec: Any, *, rgb: bool) -> Any:
    """The arrays of scenes seed0..seed0+n-1, rendered in chunks of CHUNK into data_dir (chunks already there are reused)."""
    from policy.training.scenes import TaskMapData, build_data

    out_hw = (INPUT_HW[0] // 2, INPUT_HW[1] // 2)
    parts = []
    t0 = time.perf_counter()
    for start in range(seed0, seed0 + n, CHUNK):
        count = min(CHUNK, seed0 + n - start)
        path = data_dir / f"{prefix}-{start}-{count}{'-rgb' if rgb else ''}.npz"
        if not path.is_file():
            d = build_data(range(start, start + count), spec, INPUT_HW, out_hw, rgb=rgb)
            data_dir.mkdir(parents=True, exist_ok=True)
            d.save(path)
            print(f"  {prefix}: rendered seeds {start}..{start + count - 1} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr,
                  flush=True)
        parts.append(TaskMapData.load(path))
    return _concat(parts)


def _net_config(args: argparse.Namespace) -> Any:
    """The network's config with ``--widths`` / ``--dilations`` applied (None: all defaults). Raises ConfigError."""
    from hal.errors import ConfigError
    from policy.training.taskmap import TaskMapNetConfig

    if not args.widths and not args.dilations:
        return None
    from policy.training.taskmap import TaskMapTrainConfig, channels

    height = TaskMapTrainConfig.height if args.height is None else bool(args.height)
    fields: dict[str, Any] = {"in_channels": len(channels(args.rgb, height))}
    for name, text, n in (("widths", args.widths, 2), ("dilations", args.dilations, None)):
        if not text:
            continue
        try:
            values = tuple(int(v) for v in text.split(","))
        except ValueError:
            values = ()
        if not values or any(v < 1 for v in values) or (n is not None and len(values) != n):
            want = f"{n} positive integers" if n else "positive integers"
            raise ConfigError(name, f"must be {want}, comma-separated, got {text!r}")
        fields[name] = values
    return TaskMapNetConfig(**fields)


def _augment(args: argparse.Namespace) -> dict[str, Any]:
    """``--zoom`` / ``--relief`` as TaskMapTrainConfig fields (only those given; their bounds are the config's to check).
    Raises ConfigError on a value that is not two numbers."""
    from hal.errors import ConfigError

    out: dict[str, Any] = {}
    for name, text in (("zoom", args.zoom), ("relief", args.relief)):
        if not text:
            continue
        try:
            lo, hi = (float(v) for v in text.split(","))
        except ValueError:
            raise ConfigError(name, f"must be LO,HI (two numbers), got {text!r}", hint="for example 0.7,1.4") from None
        out[f"{name}_range"] = (lo, hi)
    return out


def _train(args: argparse.Namespace) -> int:
    from policy.training.scenes import SceneSpec
    from policy.training.taskmap import TaskMapTrainConfig, multiply_accumulates, save_checkpoint, train

    for name in ("scenes", "val_scenes", "epochs", "threads"):
        _positive(name, getattr(args, name))
    net = _net_config(args)  # the configs are checked before any scene is rendered
    augment = _augment(args)
    try:
        cfg = TaskMapTrainConfig(epochs=args.epochs, max_minutes=args.max_minutes, threads=args.threads, rgb=args.rgb,
                                 seed=args.train_seed, **augment, **({} if args.height is None else {"height": args.height}),
                                 **({} if net is None else {"net": net}))
    except ValueError as exc:  # the config's own bounds (the augmentation's ranges)
        from hal.errors import ConfigError

        field = next((f for f in augment if f in str(exc)), "taskmap train")
        raise ConfigError(field, str(exc), hint="for example --zoom 0.7,1.4 --relief 0.8,1.25") from None
    run = Path(args.out)
    spec = SceneSpec(split="train")
    ranges = _ranges(args.seed_ranges) if args.seed_ranges else [(args.seed, args.scenes)]
    data = _concat([_chunks(run / "data", "train", s0, n, spec, rgb=args.rgb) for s0, n in ranges])
    val = _chunks(run / "data", "val", args.val_seed, args.val_scenes, spec, rgb=args.rgb)
    print(f"training on {len(data)} scenes (validation {len(val)}), digest {data.digest()[:16]}", file=sys.stderr, flush=True)

    def show(row: dict[str, float]) -> None:
        print(f"  epoch {row['epoch']:3.0f}  train loss {row['train_loss']:.4f}  val loss {row['val_loss']:.4f}  "
              f"({row['wall_s']:.0f} s)", file=sys.stderr, flush=True)

    result = train(data, val, cfg, progress=show)
    extra = {"scene_spec": spec.to_dict(), "seeds": {"train": [list(r) for r in ranges], "val": [args.val_seed, args.val_scenes]},
             "mmac": round(multiply_accumulates(result.net, INPUT_HW) / 1e6, 1), "input_hw": list(INPUT_HW)}
    save_checkpoint(result, run, extra=extra)
    print(json.dumps({"run": str(run), "scenes": result.scenes, "best_epoch": result.best_epoch,
                      "val_loss": min(r["val_loss"] for r in result.history), "epochs_run": len(result.history),
                      "wall_s": round(result.wall_s, 1), "data_sha256": result.data_sha256, **extra}))
    return EXIT_OK


def _export(args: argparse.Namespace) -> int:
    import tempfile

    from policy.training.taskmap import export_onnx, load_checkpoint

    net, doc = load_checkpoint(args.checkpoint)
    input_hw = tuple(doc.get("input_hw", INPUT_HW))
    metrics: dict[str, Any] = {}
    if args.eval_scenes > 0:
        with tempfile.TemporaryDirectory() as tmp:
            probe = Path(tmp) / "probe.onnx"
            export_onnx(net, doc, probe, input_hw=input_hw)  # type: ignore[arg-type]
            metrics = {"test": {**_score(probe, args.eval_scenes, args.eval_seed, "test", None, 1),
                                "split": "test", "seed": args.eval_seed}}
    for path in args.metrics:
        ev = json.loads(Path(path).read_text(encoding="utf-8"))
        metrics[Path(path).stem] = ev
    out = Path(args.out)
    staged = out.with_name(out.name + ".staged")  # the file at --out is replaced only once the metrics check passed
    meta = export_onnx(net, doc, staged, input_hw=input_hw, metrics=metrics)  # type: ignore[arg-type]
    stale = [k for k, v in metrics.items() if v.get("graph_sha256") not in (None, meta["graph_sha256"])]
    if stale:
        from hal.errors import ConfigError

        staged.unlink()
        raise ConfigError("metrics", f"{stale} were measured on another graph than this checkpoint exports",
                          hint="evaluate the model exported from this checkpoint")
    staged.replace(out)
    size = Path(args.out).stat().st_size
    print(json.dumps({"out": args.out, "bytes": size, "graph_sha256": meta["graph_sha256"], "metrics": metrics}))
    return EXIT_OK


def _score(model: Path | str, scenes: int, seed: int, split: str, families: list[str] | None, threads: int,
           pictures: str | None = None, n_pictures: int = 0) -> dict[str, Any]:
    from policy.taskmap import OnnxTaskMapSource
    from policy.training.scenes import HELD_OUT_FAMILIES, TRAIN_FAMILIES, SceneSpec, evaluate_source, render_scenes

    source = OnnxTaskMapSource(model, intra_op_threads=threads)
    if families:
        spec = SceneSpec(split="all", families=tuple(families), held_out_families=())
    else:
        spec = SceneSpec(split=split, families=TRAIN_FAMILIES, held_out_families=HELD_OUT_FAMILIES)
    kept: list[Any] = []

    def scenes_with_progress() -> Any:
        t0 = time.perf_counter()
        for i, sc in enumerate(render_scenes(range(seed, seed + scenes), spec)):
            if len(kept) < n_pictures:
                kept.append(sc)
            if (i + 1) % 25 == 0:
                print(f"  evaluated {i + 1}/{scenes} scenes ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
            yield sc

    out = evaluate_source(source, scenes_with_progress())
    out = {**out, "split": split if not families else "all", "families": families, "seed": seed, "threads": threads,
           "model": str(model), "graph_sha256": source.metadata["graph_sha256"]}
    if pictures and kept:
        from policy.training.pictures import write_pictures

        out["pictures"] = write_pictures(source, kept, Path(pictures))
    return out


def _evaluate(args: argparse.Namespace) -> int:
    _positive("scenes", args.scenes)
    _positive("threads", args.threads)
    families = [f.strip() for f in args.families.split(",") if f.strip()] if args.families else None
    if families:
        from hal.errors import ConfigError
        from hal.sim.config import FAMILIES

        bad = [f for f in families if f not in FAMILIES]
        if bad:
            raise ConfigError("families", f"unknown {bad}; known: {list(FAMILIES)}")
    out = _score(args.model, args.scenes, args.seed, args.split, families, args.threads, args.pictures, args.n_pictures)
    if not args.json:
        for t, v in out["tasks"].items():
            print(f"  {t:9s} auc {v['auc']}  iou {v['iou']}  ({v['pixels']} object pixels, {v['positive_fraction']:.2f} compatible)",
                  file=sys.stderr)
    print(json.dumps(out))
    return EXIT_OK
