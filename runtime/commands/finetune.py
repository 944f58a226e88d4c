"""`vtgrasp finetune`: fine-tune a trained model on logged grasps (the daemon's logs) and export it (training extra: torch).

    vtgrasp finetune --logs DIR [DIR ...] --base MODEL.onnx|RUN --out DIR [--sim-data DIR [--sim-weight 0.5] [--max-sim N]]
                     [--epochs 40] [--freeze stem,features,trunk] [--group-by object|family|session|scene]
                     [--held-out G1,G2 | --held-out-logs DIR ... | --held-out-fraction 0.25] [--label-source SRC ...]
                     [--lr 1e-3] [--seed 0]

Loads every logged attempt (corrupt and unlabelled ones are skipped and counted), encodes it with the encoder config stored
in the base model, holds out part of the logs by object (or family, daemon session, scene), fine-tunes with early stopping on
a validation part, and writes into DIR: the checkpoint (weights.pt, checkpoint.json), history.json, model.onnx (metadata with
the lineage: base model, logs used; parity-checked against torch) and report.json (base vs fine-tuned on the held-out logs).
Progress goes to stderr; one JSON object on stdout. Load DIR/model.onnx into a running daemon with ``PUT /model
{"path": "DIR/model.onnx"}``: the daemon swaps only when the model validates, and keeps the previous one as its fallback
(``POST /model/rollback``; also taken automatically when the new model's inference fails).

Exit codes: 0 fine-tuned, exported and checked; 1 the exported model failed the parity check (it is removed); 2 bad usage,
an unreadable base model or log, or nothing to fine-tune on (no usable attempt, too few groups for a held-out split).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_PARITY = 1
EXIT_USAGE = 2


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("finetune", help="fine-tune a model on logged grasps (held-out before/after report, ONNX with lineage)")
    p.add_argument("--logs", required=True, nargs="+", metavar="DIR", help="logged grasp dataset(s), e.g. the daemon's log dir")
    p.add_argument("--base", required=True, metavar="MODEL_OR_CHECKPOINT", help="exported .onnx model or `vtgrasp train` run dir")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (checkpoint, model.onnx, report.json)")
    p.add_argument("--sim-data", metavar="DIR", help="also train on this sim dataset (training part only)")
    p.add_argument("--sim-weight", type=float, default=0.5, help="loss weight of a sim sample next to 1 for a logged one")
    p.add_argument("--max-sim", type=int, metavar="N", help="use at most N sim attempts (first ones by id)")
    p.add_argument("--epochs", type=int, default=40, help="maximum epochs (early stopping on the validation logs)")
    p.add_argument("--patience", type=int, default=10, help="epochs without validation improvement before stopping")
    p.add_argument("--freeze", default="", metavar="PARTS",
                   help="comma-separated parts kept as the base has them: stem, features, trunk (batch-norm statistics always are)")
    p.add_argument("--group-by", choices=("object", "family", "session", "scene"), default="object",
                   help="held-out unit of the logs (no group in more than one of train / validation / held-out)")
    p.add_argument("--held-out", metavar="G1,G2", help="hold out exactly these groups (e.g. family:tool or session:ab12)")
    p.add_argument("--held-out-logs", nargs="+", metavar="DIR", default=[],
                   help="hold out these whole logs (another session or day) for the report; --logs are then only trained on")
    p.add_argument("--held-out-fraction", type=float, default=0.25, help="share of the logged attempts held out for the report")
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of the logged attempts used for early stopping")
    p.add_argument("--label-source", action="append", choices=("sim_oracle", "gripper_detection", "human"), metavar="SRC",
                   help="use only attempts whose current label comes from SRC (repeatable; default: every labelled attempt)")
    p.add_argument("--lr", type=float, default=1e-3, help="learning rate (AdamW)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--seed", type=int, default=0, help="split of the logs, batch order")
    p.add_argument("--threads", type=int, default=1, help="torch threads (1: robust on a busy shared machine)")
    p.set_defaults(func=_finetune)


def _error(exc: BaseException) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return EXIT_USAGE


def _finetune(args: argparse.Namespace) -> int:
    import torch

    from hal.errors import VtgraspError
    from policy.inputs import load_training_data
    from policy.metrics import json_safe
    from policy.training.finetune import FinetuneConfig, FinetuneError, finetune, load_base, load_logs
    from runtime.commands.train import progress_printer

    t0 = time.monotonic()
    torch.set_num_threads(max(1, args.threads))
    try:
        config = FinetuneConfig(
            seed=args.seed, group_by=args.group_by, held_out_fraction=args.held_out_fraction, val_fraction=args.val_fraction,
            held_out_groups=tuple(g for g in (args.held_out or "").split(",") if g), max_epochs=args.epochs,
            held_out_logs=tuple(args.held_out_logs),
            patience_epochs=args.patience, batch_size=args.batch_size, learning_rate=args.lr, sim_weight=args.sim_weight,
            freeze=tuple(f for f in args.freeze.split(",") if f and f != "none"), threads=args.threads,
        )
        base = load_base(args.base)
        print(f"base {base.path} ({base.kind}), encoder {base.encoder_config.get('representation')}/"
              f"{base.encoder_config.get('view')} {base.model.config.input_shape}", file=sys.stderr, flush=True)
        logs = load_logs([*args.logs, *args.held_out_logs], base.encoder_config, group_by=args.group_by,
                         label_sources=args.label_source)
        counts = logs.counts()
        print(f"logs: {counts['used']} of {counts['attempts']} attempts used; skipped {counts['corrupt']} corrupt, "
              f"{counts['unlabelled']} unlabelled, {counts['filtered_label_source']} of other label sources, "
              f"{sum(counts['unencodable'].values())} unencodable", file=sys.stderr, flush=True)
        sim = None
        if args.sim_data:
            sim = load_training_data(args.sim_data, base.encoder_config, group_by="object", max_attempts=args.max_sim)
            print(f"sim data: {len(sim)} attempts from {args.sim_data} (weight {args.sim_weight})", file=sys.stderr, flush=True)
        t_loaded = time.monotonic()
        bar = progress_printer(total_epochs=args.epochs)
        result = finetune(base, logs, config=config, sim=sim, out_dir=args.out, progress=bar)
        bar.close()
    except FinetuneError as exc:
        if "differs from torch" in str(exc):
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_PARITY
        return _error(exc)
    except (VtgraspError, OSError, ValueError) as exc:
        return _error(exc)
    r = result.report
    out: dict[str, Any] = {
        "out": str(Path(args.out)),
        "model": str(result.onnx_path) if result.onnx_path else None,
        "checkpoint": str(Path(args.out) / "checkpoint.json"),
        "report": str(Path(args.out) / "report.json"),
        "base": r["base"],
        "counts": r["counts"],
        "split": {k: ({kk: vv for kk, vv in v.items() if kk != "group_ids"} if isinstance(v, dict) else v)
                  for k, v in r["split"].items()},
        "held_out": r["held_out"],
        "epochs_run": r["training"]["epochs_run"],
        "best_epoch": r["training"]["best_epoch"],
        "lineage": r.get("export", {}).get("lineage"),
        "parity_max_abs_diff": r.get("export", {}).get("parity_max_abs_diff"),
        "wall_s": {"load": round(t_loaded - t0, 2), "finetune": r["wall_s"]["total"], "total": round(time.monotonic() - t0, 2)},
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
    }
    before, after = r["held_out"]["before"]["error_rate"], r["held_out"]["after"]["error_rate"]
    print(f"held-out error rate on {r['split']['held_out']['n']} logged attempts: base {before:.3f} -> fine-tuned {after:.3f}",
          file=sys.stderr, flush=True)
    print(json.dumps(json_safe(out)))
    return EXIT_OK
