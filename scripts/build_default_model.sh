#!/usr/bin/env bash
# Rebuild the shipped default model, models/vtgrasp-default.onnx, from scratch: collect -> train -> export -> evaluate.
#
# The exact commands and seeds of the shipped model (run from the repository root; about 6 minutes on 2 idle CPU cores, 25 on busy ones:
# 3.5 + 2 minutes of SAPIEN collection with 2 workers on idle cores, under a minute of training, seconds for the rest). The
# datasets of the shipped model were collected in one run each on 2026-12-13 (earlier ones in resumed parts); a scene's grasps
# depend only on the run seed and the scene index, not on the worker count or on resuming, so this is the same data.
#
#   vtgrasp collect --out runs/data-train --scenes 450 --grasps-per-scene 6 --workers 2 --seed 1000 \
#       --objects mug,bottle,box,can,tool,convex
#   vtgrasp collect --out runs/data-heldout --scenes 480 --grasps-per-scene 6 --workers 2 --seed 5000 \
#       --objects bowl,composite --split all
#   vtgrasp train --data runs/data-train --test-data runs/data-heldout --group-by object \
#       --representation constant --view crop --size 60x80 --seed 0 --epochs 25 --patience 5 --evals-per-epoch 2 \
#       --out runs/default-model
#   vtgrasp export --checkpoint runs/default-model --out models/vtgrasp-default.onnx --seed 0
#   vtgrasp evaluate --model models/vtgrasp-default.onnx --data runs/data-heldout --split test
#
# The training families (mug, bottle, box, can, tool, convex; the object library's "train" split, which keeps every 5th
# shape id out) are separate from the test families (bowl, composite), so the test metrics stored in the model's metadata
# are on object families it never saw. No task channel: the robot has no task heat-map source, and the daemon refuses
# a task-channel model there (runtime.daemon.service.load_model). Why this representation, view and size:
# docs/results.md ("Tactile representations") and models/README.md.
#
# Reproducibility: scene seeds follow from --seed, training is seeded (split, initialisation, batch order, dropout) and
# runs on 1 torch thread, so a rebuild on the same software versions gives the same model; another PhysX / torch build
# can change the collected grasps or the float rounding, and with them the weights (the metadata records the versions).
#
# Environment overrides (all optional): VTGRASP (the CLI, default .venv/bin/vtgrasp), RUNS (default runs), OUT (default
# models/vtgrasp-default.onnx), WORKERS (default 2), SCENES_TRAIN (450), SCENES_HELDOUT (480), GRASPS_PER_SCENE (6),
# EPOCHS (25). A dataset directory that already exists is resumed (vtgrasp collect --resume), not collected again, so an
# interrupted build continues where it stopped; delete RUNS/data-train and RUNS/data-heldout to start from nothing.
# A smoke run of the whole pipeline in a few minutes:
#   RUNS=/tmp/vt-smoke OUT=/tmp/vt-smoke/model.onnx SCENES_TRAIN=16 SCENES_HELDOUT=10 EPOCHS=2 scripts/build_default_model.sh
set -euo pipefail

cd "$(dirname "$0")/.."
VTGRASP=${VTGRASP:-.venv/bin/vtgrasp}
RUNS=${RUNS:-runs}
OUT=${OUT:-models/vtgrasp-default.onnx}
WORKERS=${WORKERS:-2}
SCENES_TRAIN=${SCENES_TRAIN:-450}
SCENES_HELDOUT=${SCENES_HELDOUT:-480}
GRASPS_PER_SCENE=${GRASPS_PER_SCENE:-6}
EPOCHS=${EPOCHS:-25}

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

collect "$RUNS/data-train" "$SCENES_TRAIN" --grasps-per-scene "$GRASPS_PER_SCENE" --seed 1000 \
  --objects mug,bottle,box,can,tool,convex
collect "$RUNS/data-heldout" "$SCENES_HELDOUT" --grasps-per-scene "$GRASPS_PER_SCENE" --seed 5000 \
  --objects bowl,composite --split all
"$VTGRASP" dataset info "$RUNS/data-train" --json
"$VTGRASP" dataset info "$RUNS/data-heldout" --json

echo "== training $RUNS/default-model" >&2
rm -rf "$RUNS/default-model"
"$VTGRASP" train --data "$RUNS/data-train" --test-data "$RUNS/data-heldout" --group-by object \
  --representation "$REPRESENTATION" --view "$VIEW" --size "$SIZE" --seed 0 --epochs "$EPOCHS" --patience 5 --evals-per-epoch 2 \
  --out "$RUNS/default-model"

echo "== exporting $OUT" >&2
mkdir -p "$(dirname "$OUT")"
"$VTGRASP" export --checkpoint "$RUNS/default-model" --out "$OUT" --seed 0

echo "== evaluating $OUT on the held-out families" >&2
"$VTGRASP" evaluate --model "$OUT" --data "$RUNS/data-heldout" --split test --plot "$RUNS/default-model/error_vs_steps.svg"
