#!/usr/bin/env bash
# Rebuild the shipped task-map model, models/vtgrasp-taskmap.onnx, from scratch: render -> train -> export (with held-out
# metrics in its metadata) -> evaluate -> pictures.
#
#   vtgrasp taskmap train --out runs/taskmap-model --scenes $SCENES --seed 100000 --val-scenes 100 --val-seed 200000 \
#       --epochs $EPOCHS --max-minutes $MAX_MINUTES --threads 2 --train-seed 0
#   vtgrasp taskmap export --checkpoint runs/taskmap-model --out models/vtgrasp-taskmap.onnx --eval-scenes 100 --eval-seed 300000
#   vtgrasp taskmap evaluate --model models/vtgrasp-taskmap.onnx --scenes 200 --seed 400000 --split test --json
#   vtgrasp taskmap evaluate --model models/vtgrasp-taskmap.onnx --scenes 100 --seed 500000 --families bowl,composite --json
#
# Training scenes: the object library's train split of the families mug, bottle, box, can, tool, convex (every 5th shape
# id held out), 1-5 objects, the head camera with D435-like depth noise; validation: other seeds of the same split (it
# picks the epoch); the test (metadata and the evaluate lines): held-out shapes of those families plus every shape of the
# families bowl and composite, which training never sees. Depth only (no colour): any depth camera can feed it.
# Scene chunks already rendered under RUNS/taskmap-model/data are reused, so an interrupted build continues.
#
# Rendering costs about 0.3 s a scene on an idle core (5 s on the loaded shared machine), training MAX_MINUTES.
# Environment overrides: VTGRASP (default .venv/bin/vtgrasp), RUNS (runs), OUT (models/vtgrasp-taskmap.onnx),
# SCENES (600), EPOCHS (12), MAX_MINUTES (12), EVAL_SCENES (100). Smoke run:
#   RUNS=/tmp/tm-smoke OUT=/tmp/tm-smoke/m.onnx SCENES=6 EPOCHS=1 EVAL_SCENES=2 scripts/build_taskmap_model.sh
set -euo pipefail

cd "$(dirname "$0")/.."
VTGRASP=${VTGRASP:-.venv/bin/vtgrasp}
RUNS=${RUNS:-runs}
OUT=${OUT:-models/vtgrasp-taskmap.onnx}
SCENES=${SCENES:-600}
EPOCHS=${EPOCHS:-12}
MAX_MINUTES=${MAX_MINUTES:-12}
EVAL_SCENES=${EVAL_SCENES:-100}

echo "== training $RUNS/taskmap-model" >&2
"$VTGRASP" taskmap train --out "$RUNS/taskmap-model" --scenes "$SCENES" --seed 100000 --val-scenes 100 --val-seed 200000 \
  --epochs "$EPOCHS" --max-minutes "$MAX_MINUTES" --threads 2 --train-seed 0

echo "== exporting $OUT" >&2
mkdir -p "$(dirname "$OUT")"
"$VTGRASP" taskmap export --checkpoint "$RUNS/taskmap-model" --out "$OUT" --eval-scenes "$EVAL_SCENES" --eval-seed 300000

echo "== evaluating $OUT on held-out scenes" >&2
"$VTGRASP" taskmap evaluate --model "$OUT" --scenes "$EVAL_SCENES" --seed 400000 --split test --json \
  --pictures "$RUNS/taskmap-model/pictures" --n-pictures 4
