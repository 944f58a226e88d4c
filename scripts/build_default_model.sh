#!/usr/bin/env bash
# Rebuild the shipped default model, models/vtgrasp-default.onnx, from scratch: collect -> train -> export -> evaluate.
#
# The exact commands and seeds of the shipped model (run from the repository root). Since 2026-12-16 the data are
# collected under the realistic regime (hal.sim.regime, docs/regime.md: randomized mass, centre of mass, friction,
# hand-eye, depth, finger force and speed) with the wide taxel layout (hal/description/takktile_3f_wide.json, the
# default), so the model learns the failures the camera cannot see from taxels that cover the pads. About 45 minutes of
# SAPIEN collection with 2 workers on 2 idle cores (1.9 labelled grasps/s), 2-4 minutes of training:
#
#   vtgrasp collect --out runs/data-train-realistic --scenes 500 --grasps-per-scene 8 --workers 2 --seed 7000 \
#       --objects mug,bottle,box,can,tool,convex --regime realistic
#   vtgrasp collect --out runs/data-heldout-realistic --scenes 100 --grasps-per-scene 8 --workers 2 --seed 9000 \
#       --objects bowl,composite --split all --regime realistic
#   vtgrasp train --data runs/data-train-realistic --test-data runs/data-heldout-realistic --group-by object \
#       --representation constant --view crop --size 60x80 --seed 0 --epochs 25 --patience 5 --evals-per-epoch 2 \
#       --out runs/default-model
#   vtgrasp export --checkpoint runs/default-model --out models/vtgrasp-default.onnx --seed 0
#   vtgrasp evaluate --model models/vtgrasp-default.onnx --data runs/data-heldout-realistic --split test
#
# and the depth-only network of the same data (representation none), the GQ-CNN-style ranking baseline of
# benchmarks/bench_runtime.py --ranker-model (written to RUNS/depth-ranker.onnx; not shipped, the daemon does not use it):
#
#   vtgrasp train ... --representation none ... --out runs/depth-ranker && vtgrasp export ... --out runs/depth-ranker.onnx
#
# The training families (mug, bottle, box, can, tool, convex; the object library's "train" split, which keeps every 5th
# shape id out) are separate from the test families (bowl, composite), so the test metrics stored in the model's metadata
# are on object families it never saw. No task channel: the daemon's task maps come from a separate model
# (models/vtgrasp-taskmap.onnx), and a grasp model without a task channel runs whatever the map source. Why this
# representation, view and size: docs/results.md ("Tactile representations") and models/README.md.
#
# Reproducibility: scene seeds follow from --seed, training is seeded (split, initialisation, batch order, dropout) and
# runs on 1 torch thread, so a rebuild on the same software versions gives the same model; another PhysX / torch build
# can change the collected grasps or the float rounding, and with them the weights (the metadata records the versions).
#
# Environment overrides (all optional): VTGRASP (the CLI, default .venv/bin/vtgrasp), RUNS (default runs), OUT (default
# models/vtgrasp-default.onnx), WORKERS (default 2), SCENES_TRAIN (500), SCENES_HELDOUT (100), GRASPS_PER_SCENE (8),
# EPOCHS (25), REGIME (realistic). A dataset directory that already exists is resumed (vtgrasp collect --resume), not
# collected again, so an interrupted build continues where it stopped; delete RUNS/data-train-realistic and
# RUNS/data-heldout-realistic to start from nothing. A smoke run of the whole pipeline in a few minutes:
#   RUNS=/tmp/vt-smoke OUT=/tmp/vt-smoke/model.onnx SCENES_TRAIN=16 SCENES_HELDOUT=10 EPOCHS=2 scripts/build_default_model.sh
set -euo pipefail

cd "$(dirname "$0")/.."
VTGRASP=${VTGRASP:-.venv/bin/vtgrasp}
RUNS=${RUNS:-runs}
OUT=${OUT:-models/vtgrasp-default.onnx}
WORKERS=${WORKERS:-2}
SCENES_TRAIN=${SCENES_TRAIN:-500}
SCENES_HELDOUT=${SCENES_HELDOUT:-100}
GRASPS_PER_SCENE=${GRASPS_PER_SCENE:-8}
EPOCHS=${EPOCHS:-25}
REGIME=${REGIME:-realistic}
TRAIN=$RUNS/data-train-$REGIME
HELDOUT=$RUNS/data-heldout-$REGIME

# The encoder config of the shipped model (see the header); not overridable, so the script always builds that model.
REPRESENTATION=constant
VIEW=crop
SIZE=60x80

collect() {  # collect DIR SCENES ARGS...: collect scenes 0..SCENES-1 into DIR, or resume DIR when it exists
  local dir=$1 scenes=$2
  shift 2
  if [ -f "$dir/collect.json" ]; then
    echo "== resuming $dir (its other settings come from $dir/collect.json)" >&2
    "$VTGRASP" collect --out "$dir" --scenes "$scenes" --resume --no-progress --workers "$WORKERS"
  else
    echo "== collecting $dir" >&2
    "$VTGRASP" collect --out "$dir" --scenes "$scenes" --no-progress --workers "$WORKERS" "$@"
  fi
}

collect "$TRAIN" "$SCENES_TRAIN" --grasps-per-scene "$GRASPS_PER_SCENE" --seed 7000 \
  --objects mug,bottle,box,can,tool,convex --regime "$REGIME"
collect "$HELDOUT" "$SCENES_HELDOUT" --grasps-per-scene "$GRASPS_PER_SCENE" --seed 9000 \
  --objects bowl,composite --split all --regime "$REGIME"
"$VTGRASP" dataset info "$TRAIN" --json
"$VTGRASP" dataset info "$HELDOUT" --json

echo "== training $RUNS/default-model" >&2
rm -rf "$RUNS/default-model"
"$VTGRASP" train --data "$TRAIN" --test-data "$HELDOUT" --group-by object \
  --representation "$REPRESENTATION" --view "$VIEW" --size "$SIZE" --seed 0 --epochs "$EPOCHS" --patience 5 --evals-per-epoch 2 \
  --out "$RUNS/default-model"

echo "== exporting $OUT" >&2
mkdir -p "$(dirname "$OUT")"
"$VTGRASP" export --checkpoint "$RUNS/default-model" --out "$OUT" --seed 0

echo "== evaluating $OUT on the held-out families" >&2
"$VTGRASP" evaluate --model "$OUT" --data "$HELDOUT" --split test --plot "$RUNS/default-model/error_vs_steps.svg"

echo "== the depth-only ranking baseline $RUNS/depth-ranker.onnx (bench_runtime --ranker-model)" >&2
rm -rf "$RUNS/depth-ranker"
"$VTGRASP" train --data "$TRAIN" --test-data "$HELDOUT" --group-by object \
  --representation none --view "$VIEW" --size "$SIZE" --seed 0 --epochs "$EPOCHS" --patience 5 --evals-per-epoch 2 \
  --out "$RUNS/depth-ranker"
"$VTGRASP" export --checkpoint "$RUNS/depth-ranker" --out "$RUNS/depth-ranker.onnx" --seed 0
