#!/usr/bin/env bash
# Rebuild the shipped task-map model, models/vtgrasp-taskmap.onnx: render -> train -> export -> evaluate on held-out
# scenes -> export again with those metrics in the metadata (the same graph: the export checks its checksum).
#
# The exact commands of the shipped model (2026-12-24, on the 2-core machine, 14 minutes of training: the 300 epochs
# ended before the 35-minute budget):
#   vtgrasp taskmap train --out runs/tm-height --seed-ranges 100000:1000 --val-scenes 100 --val-seed 200000 \
#       --epochs 300 --max-minutes 35 --threads 1 --train-seed 0 --widths 24,48 --dilations 2,4 --zoom 0.67,1.25 \
#       --relief 0.8,1.25 --height
#   vtgrasp taskmap export --checkpoint runs/tm-height --out models/vtgrasp-taskmap.onnx
#   vtgrasp taskmap evaluate --model models/vtgrasp-taskmap.onnx --scenes 30 --seed 400000 --split test --json \
#       --pictures docs/taskmap --n-pictures 3 > runs/taskmap-eval/test.json
#   vtgrasp taskmap export --checkpoint runs/tm-height --out models/vtgrasp-taskmap.onnx --metrics runs/taskmap-eval/test.json
# How it was chosen:
#   - The height channel (--height; the default now): each pixel's height above the table plane, fit per frame to the
#     back-projected depth with the camera intrinsics, as a third input channel. Against the same network, data and
#     augmentation without it, on validation scenes: per pixel (30 scenes, seeds 420000-) mean AUC 0.938 against 0.872,
#     pour IoU 0.64 against 0.52, the held-out families' object IoU 0.94 against 0.75; in closed loop (bench_mission,
#     predicted_map and touch_predicted_map, 400 scenes, seeds 40000- and 41000-) the same within noise: -0.5 and -0.3
#     points, paired (docs/benchmarks.md, "The height channel").
#   - The shape augmentation (--zoom, --relief; the defaults now) against none, on the same data, network and epochs.
#     Four settings were trained; each was scored per pixel on 30 validation scenes of the test split (seeds 420000-)
#     and in closed loop on 200 validation scenes (bench_mission, seeds 40000-, predicted_map and touch_predicted_map).
#     ZOOM=0.67,1.25 RELIEF=0.8,1.25 had the highest closed-loop task success: 0.670 / 0.680, against 0.650 / 0.645
#     without augmentation (docs/benchmarks.md, "Shape augmentation for the task-map model").
#   - Before (2026-12-23): the same network without augmentation, validation loss 0.064, against 0.097 for the model
#     before it (500 scenes). A wider network (WIDTHS=32,64 DILATIONS=2,4,8) reached 0.062 but was the lowest of the
#     three in closed loop on validation (0.629), so the network stayed.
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
# defaults: 24,48 and 2,4), ZOOM and RELIEF (the shape augmentation's defaults: 0.67,1.25 and 0.8,1.25; 1,1 and 1,1 turn
# it off), EVAL_SCENES (30), PICTURES (docs/taskmap).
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
ZOOM=${ZOOM:-0.67,1.25}
RELIEF=${RELIEF:-0.8,1.25}
EVAL_SCENES=${EVAL_SCENES:-30}
PICTURES=${PICTURES:-docs/taskmap}

echo "== training $RUNS/taskmap-model" >&2
"$VTGRASP" taskmap train --out "$RUNS/taskmap-model" --seed-ranges "$SEED_RANGES" --val-scenes 100 --val-seed 200000 \
  --epochs "$EPOCHS" --max-minutes "$MAX_MINUTES" --threads "$THREADS" --train-seed 0 --widths "$WIDTHS" \
  --dilations "$DILATIONS" --zoom "$ZOOM" --relief "$RELIEF" --height

echo "== exporting $OUT" >&2
mkdir -p "$(dirname "$OUT")" "$RUNS/taskmap-eval"
"$VTGRASP" taskmap export --checkpoint "$RUNS/taskmap-model" --out "$OUT"

echo "== evaluating $OUT on held-out scenes" >&2
"$VTGRASP" taskmap evaluate --model "$OUT" --scenes "$EVAL_SCENES" --seed 400000 --split test --json \
  --pictures "$PICTURES" --n-pictures 3 > "$RUNS/taskmap-eval/test.json"

echo "== exporting $OUT with the held-out metrics" >&2
"$VTGRASP" taskmap export --checkpoint "$RUNS/taskmap-model" --out "$OUT" --metrics "$RUNS/taskmap-eval/test.json"
