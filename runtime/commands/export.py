"""`vtgrasp export`: a training checkpoint to a self-describing ONNX model (needs the training extra: torch, onnx).

    vtgrasp export --checkpoint RUN --out model.onnx

Writes the model with its metadata inside (encoder config, inputs, outputs, normalisation, training summary, versions,
lineage), then checks that onnxruntime and torch agree within 1e-5 on fresh random inputs. Prints one JSON object.

Exit codes: 0 exported and checked; 1 the parity check failed (the file is removed); 2 unreadable checkpoint or bad usage.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_OK = 0
EXIT_PARITY = 1
EXIT_USAGE = 2
PARITY_TOL = 1e-5


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a training checkpoint to ONNX (metadata inside, parity-checked)")
    p.add_argument("--checkpoint", required=True, metavar="RUN", help="run directory or its checkpoint.json")
    p.add_argument("--out", required=True, metavar="MODEL.onnx", help="the ONNX file to write")
    p.add_argument("--parity-batch", type=int, default=16, help="random inputs for the torch/onnxruntime parity check")
    p.add_argument("--seed", type=int, default=0, help="seed of the parity inputs")
    p.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    from policy.training.export import export_checkpoint, parity_max_abs_diff
    from policy.training.train import load_checkpoint

    out = Path(args.out)
    meta = export_checkpoint(args.checkpoint, out)
    model, _ = load_checkpoint(args.checkpoint)
    diff = parity_max_abs_diff(model, out, batch=args.parity_batch, seed=args.seed)
    result = {
        "out": str(out),
        "bytes": out.stat().st_size,
        "input": meta["inputs"][0],
        "outputs": [o["name"] for o in meta["outputs"]],
        "channel_names": meta["channel_names"],
        "graph_sha256": meta["graph_sha256"],
        "lineage": [e["kind"] for e in meta["lineage"]],
        "parity_max_abs_diff": diff,
        "parity_ok": diff <= PARITY_TOL,
    }
    print(json.dumps(result))
    if diff > PARITY_TOL:
        out.unlink(missing_ok=True)
        print(f"error: onnxruntime and torch differ by {diff:.3g} (> {PARITY_TOL}); {out} removed", file=sys.stderr)
        return EXIT_PARITY
    return EXIT_OK
