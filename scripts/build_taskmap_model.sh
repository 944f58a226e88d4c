#!/usr/bin/env bash
# Rebuild the shipped task-map model, models/vtgrasp-taskmap.onnx: render -> train -> export -> evaluate on held-out
# scenes -> export again with those metrics in the metadata (the same graph: the export checks its checksum).
#
# The exact commands of the shipped model (2026-12-23, on the 2-core machine with one other job running, 10 minutes of
# training: the 300 epochs ended before the 35-minute budget):
#   vtgrasp taskmap train --out runs/taskmap-model-1000 --seed-ranges 100000:1000 --val-scenes 100 --val-seed 200000 \
#       --epochs 300 --max-minutes 35 --threads 1 --train-seed 0
#   vtgrasp taskmap export --checkpoint runs/taskmap-model-1000 --out models/vtgrasp-taskmap.onnx
#   vtgrasp taskmap evaluate --model models/vtgrasp-taskmap.onnx --scenes 30 --seed 400000 --split test --json \
#       --pictures docs/taskmap --n-pictures 3 > runs/taskmap-eval/test.json
#   vtgrasp taskmap export --checkpoint runs/taskmap-model-1000 --out models/vtgrasp-taskmap.onnx --metrics runs/taskmap-eval/test.json
# How it was chosen:
#   - Validation loss over the same 100 validation scenes: 0.064, against 0.097 for the model shipped before
#     (2026-12-16: 500 scenes, --seed-ranges 100000:300,100500:200, --epochs 200 --max-minutes 28 --threads 2).
#   - A wider network (WIDTHS=32,64 DILATIONS=2,4,8, 13 minutes on 2 threads) reached 0.062.
#   - In closed loop on 200 validation scenes (bench_mission, seeds 40000-) its predicted-map task success was the
#     lowest of the three: 0.629 against 0.645 here and 0.635 before, with pour down 6 scenes. So this network stays
#     (docs/benchmarks.md, "the retrained task-map model").
#
# Training scenes: the object library's train split of the families mug, bottle, box, can, tool, convex (every 5th shape
# id held out), 1-5 objects, the head camera with D435-like depth noise; validation: other seeds of the same split (it
# picks the epoch); test: held-out shapes of those families plus every shape of bowl and composite, which training never
# sees. Depth only (no colour): any depth camera can feed it. Scene chunks already rendered under
# RUNS/taskmap-model/data are reused, so an interrupted build continues. The training budget is wall-clock
# (--max-minutes; the learning rate anneals over it), so on a busier or idler machine the run takes more or fewer steps
# and the weights differ; the metadata records the steps taken (training.epochs_run) and the data digest.
#
# Rendering costs about 0.3 s a scene on an idle core (5 s on the loaded shared machine).
# Environment overrides: VTGRASP (default .venv/bin/vtgrasp), RUNS (runs), OUT (models/vtgrasp-taskmap.onnx),
# SEED_RANGES (100000:1000), EPOCHS (300), MAX_MINUTES (35), THREADS (1), WIDTHS and DILATIONS (the network's
# defaults: 24,48 and 2,4), EVAL_SCENES (30), PICTURES (docs/taskmap).
# Smoke run: RUNS=/tmp/tm-smoke OUT=/tmp/tm-smoke/m.onnx PICTURES=/tmp/tm-smoke/pics SEED_RANGES=100000:4 EPOCHS=1 \
#   EVAL_SCENES=2 scripts/build_taskmap_model.sh
set -euo pipefail

cd "$(dirname "$0")/.."
VTGRASP=${VTGRASP:-.venv/bin/vtgrasp}
RUNS=${RUNS:-runs}
OUT=${OUT:-models/vtgrasp-taskmap.onnx}
SEED_RANGES=${SEED_RANGES:-100000:1000}
EPOCHS=${EPOCHS:-300}
MAX_MINUTES=${MAX_MINUTES:-35}
THREADS=${THREADS:-1}
WIDTHS=${WIDTHS:-24,48}
DILATIONS=${DILATIONS:-2,4}
EVAL_SCENES=${EVAL_SCENES:-30}
PICTURES=${PICTURES:-docs/taskmap}

echo "== training $RUNS/taskmap-model" >&2
"$VTGRASP" taskmap train --out "$RUNS/taskmap-model" --seed-ranges "$SEED_RANGES" --val-scenes 100 --val-seed 200000 \
  --epochs "$EPOCHS" --max-minutes "$MAX_MINUTES" --threads "$THREADS" --train-seed 0 --widths "$WIDTHS" \
  --dilations "$DILATIONS"

echo "== exporting $OUT" >&2
mkdir -p "$(dirname "$OUT")" "$RUNS/taskmap-eval"
"$VTGRASP" taskmap export --checkpoint "$RUNS/taskmap-model" --out "$OUT"

echo "== evaluating $OUT on held-out scenes" >&2
"$VTGRASP" taskmap evaluate --model "$OUT" --scenes "$EVAL_SCENES" --seed 400000 --split test --json \
  --pictures "$PICTURES" --n-pictures 3 > "$RUNS/taskmap-eval/test.json"

echo "== exporting $OUT with the held-out metrics" >&2
"$VTGRASP" taskmap export --checkpoint "$RUNS/taskmap-model" --out "$OUT" --metrics "$RUNS/taskmap-eval/test.json"
