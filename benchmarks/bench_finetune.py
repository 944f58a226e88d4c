"""Fine-tuning on logged grasps of a shifted sim domain (the proxy for the real robot): wall time, peak memory, held-out error.

    .venv/bin/python benchmarks/bench_finetune.py --work runs/bench_finetune [--logged 500] [--seeds 3]

Every step is cached in ``--work`` (delete a step's directory to redo it), so a rerun only repeats the fine-tuning:

1. ``sim/``: nominal sim data for the base model, ``vtgrasp collect --split train --objects`` every family but ``tool``
   (``--sim-scenes`` scenes, 4 labelled grasps each, good and poor picks).
2. ``base/`` + ``base.onnx``: the base model, ``vtgrasp train`` on it (``--representation``, crop view, ``--size``).
3. ``logs/`` and ``logs-heldout/``: the proxy "real" logs, two daemon sessions on different scenes. The daemon service
   (runtime.daemon, all devices simulated) runs the grasp-selection loop with the base model under the documented domain
   shift :data:`SHIFT`, one grasp request per fresh seeded scene, in exploration mode (``selection.threshold = 0``: every
   closed grasp is lifted, so every one gets a label; with the model's threshold a rejected grasp is never lifted and
   stays unlabelled), until ``--logged`` attempts are labelled (``--heldout`` for the second session).
4. The timed part: ``vtgrasp finetune --logs logs --held-out-logs logs-heldout --base base.onnx --out ft-<seed>`` in a
   subprocess per seed (the seed picks the train / validation objects of ``logs`` and the batch order); its wall time
   and peak resident memory (``os.wait4``) are measured. ``logs-heldout`` is only scored, never trained on.
5. The comparison, in the same run: the base model and a network trained from scratch on the same logs
   (``vtgrasp train --data logs --test-data logs-heldout``), all scored on the held-out session.
6. ``--curve``: fine-tuned vs from scratch (the same train / validation / held-out split, in this process) when only N of
   the logged attempts are available, median over the seeds.

Ends with one JSON line: ``finetune_s`` (median wall time of a fine-tuning run, loading and encoding the logs included),
``heldout_error_before`` / ``heldout_error_after`` (base model / median fine-tuned model on the held-out session),
``peak_rss_mb`` (largest peak RSS of a fine-tuning run), the scratch baseline, counts and the shift.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
VTGRASP = [sys.executable, "-m", "runtime.cli"]
BASE_FAMILIES = ("mug", "bottle", "bowl", "box", "can", "composite", "convex")  # "tool" is never seen by the base model

# The documented domain shift of the proxy robot (hal.sim configs; the base model's sim data uses the defaults in brackets).
# The daemon config's device sections (top level, as in a daemon YAML file) and its sim section.
SHIFT: dict[str, Any] = {
    "gripper": {"type": "sim", "finger_friction": 0.6},  # worn finger pads [1.5]
    "tactile": {"type": "sim", "transmission": 0.25, "noise_kpa": 0.4,  # taxel gain +67 % [0.15], 4x the noise [0.1 kPa]
                # 10 of the 30 cells dead (never answer): the distal strips of fingers A and B [none]
                "dead_cells": [f"taxel_{f}_distal_{i}" for f in "ab" for i in range(5)]},
    "camera": {"type": "sim", "noise_seed": 1},  # the same D435 noise model, other noise draws [0]
    "arm": {"type": "sim"},
    "sim": {"world": {
        "split": "test",  # held-out shapes of the base families, and the held-out family:
        "held_out_families": ["tool"],  # an object family the base model never saw
        "object_friction": [0.2, 0.4],  # slipperier objects [0.5, 1.0]
        "mass_scale_kg": [0.1, 0.8],  # heavier objects [0.05, 0.5]
    }},
}


def _run(cmd: list[str], *, log_file: Path) -> dict[str, Any]:
    """Run a vtgrasp command; returns its last stdout line as JSON, its wall time and its peak RSS (MB)."""
    t0 = time.monotonic()
    with open(log_file, "w") as err:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True)
        assert proc.stdout is not None
        out = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[2:])} failed with exit code {proc.returncode}; see {log_file}")
    lines = [ln for ln in out.strip().splitlines() if ln.startswith("{")]
    return {"json": json.loads(lines[-1]) if lines else None, "wall_s": wall, "peak_rss_mb": usage.ru_maxrss / 1024.0}


def make_proxy_logs(out: Path, model: Path, *, labelled: int, seed: int, max_requests: int) -> dict[str, Any]:
    """Run the daemon service in sim under SHIFT until ``labelled`` attempts are logged with a label (see the docstring)."""
    from policy.dataset import DatasetReader
    from runtime.daemon.config import sim_config
    from runtime.daemon.service import DaemonService, ServiceError

    cfg = sim_config({**SHIFT, "sim": {**SHIFT["sim"], "seed": seed}, "model": {"path": str(model)},
                      "log": {"dir": str(out), "durable": False}, "selection": {"threshold": 0.0},
                      "api": {"bind": "127.0.0.1:0"}})
    svc = DaemonService(cfg).start()
    if not svc.wait_ready(600):
        raise SystemExit("the sim daemon did not start")
    outcomes: dict[str, int] = {}
    n = 0
    t0 = time.monotonic()
    try:
        got = 0
        refused = 0
        while got < labelled and n < max_requests:
            try:
                job = svc.submit_grasp(("carry", "pour", "handover", "open")[n % 4])
            except ServiceError as exc:  # a device fault after an error (e.g. the arm blocked): recover, as a client would
                refused += 1
                if refused > 20:
                    raise SystemExit(f"the sim daemon keeps refusing grasps: {exc.message}") from exc
                svc.submit_recover().done.wait(60)
                time.sleep(1.0)
                continue
            refused = 0
            n += 1
            if not job.done.wait(300):
                raise SystemExit(f"grasp request {n} did not finish")
            d = job.to_dict()
            outcomes[str(d["outcome"])] = outcomes.get(str(d["outcome"]), 0) + 1
            got += sum(1 for a in d["attempts"] if a.get("lifted"))
            if n % 50 == 0:
                print(f"  proxy logs: {n} requests, about {got} labelled attempts, {time.monotonic() - t0:.0f} s",
                      file=sys.stderr, flush=True)
    finally:
        svc.shutdown(timeout_s=30)
    with DatasetReader(out) as r:
        info = r.info()
        disagree = sum(1 for a in r.attempts(labelled_only=True)
                       if a.meta.get("held") is not None and bool(a.meta["held"]) != a.labels.grasp_success)
    return {"requests": n, "outcomes": outcomes, "attempts": info.attempts, "labelled": info.positives + info.negatives,
            "positives": info.positives, "unlabelled": info.unlabelled, "wall_s": round(time.monotonic() - t0, 1),
            "gripper_detection_disagrees_with_oracle": disagree}


def learning_curve(w: Path, base_onnx: Path, sizes: list[int], *, seeds: int) -> list[dict[str, Any]]:
    """Held-out error of fine-tuning vs training from scratch on N randomly drawn logged attempts (same split for both)."""
    import numpy as np

    from policy.training.finetune import FinetuneConfig, LogData, finetune, load_base, load_logs
    from policy.training.train import TrainConfig, train_model

    if not sizes:
        return []
    print(f"6. fine-tuned vs from scratch on {sizes} logged attempts", file=sys.stderr, flush=True)
    base = load_base(base_onnx)
    held_dir = str(w / "logs-heldout")
    logs = load_logs([str(w / "logs"), held_dir], base.encoder_config)
    pool, held = np.flatnonzero(logs.log_index == 0), np.flatnonzero(logs.log_index == 1)
    out = []
    for n in sizes:
        ft, sc = [], []
        for seed in range(seeds):
            pick = np.sort(np.random.default_rng(seed).choice(pool, size=min(n, pool.size), replace=False))
            idx = np.concatenate([pick, held])
            part = LogData(data=logs.data.subset(idx), uids=[logs.uids[i] for i in idx],
                           attempt_ids=[logs.attempt_ids[i] for i in idx], log_index=logs.log_index[idx], logs=logs.logs,
                           logged_prob=logs.logged_prob[idx], logged_model=[logs.logged_model[i] for i in idx])
            r = finetune(base, part, config=FinetuneConfig(seed=seed, held_out_logs=(held_dir,)))
            ft.append(r.report["held_out"]["after"]["error_rate"])
            scratch = train_model(part.data, config=TrainConfig(seed=seed), split=r.split)
            sc.append(scratch.metadata["training"]["test_metrics"]["error_rate"])
        out.append({"n": n, "finetune": statistics.median(ft), "scratch": statistics.median(sc), "finetune_runs": ft,
                    "scratch_runs": sc})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "bench_finetune", help="cache directory of every step")
    ap.add_argument("--logged", type=int, default=500, help="labelled proxy-real attempts to fine-tune on")
    ap.add_argument("--heldout", type=int, default=500, help="labelled proxy-real attempts of the held-out session")
    ap.add_argument("--sim-scenes", type=int, default=400, help="scenes of nominal sim data for the base model")
    ap.add_argument("--representation", default="constant", choices=("none", "constant", "z", "thickness", "normal"))
    ap.add_argument("--size", default="48x48", help="network input of the base model (crop view)")
    ap.add_argument("--seeds", type=int, default=3, help="fine-tuning runs (seeds: held-out objects and batch order)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--workers", type=int, default=1, help="collection workers (the machine is shared)")
    ap.add_argument("--curve", default="50,100,200", help="log sizes of the fine-tune vs scratch curve ('' for none)")
    ap.add_argument("--base", type=Path, default=None,
                    help="fine-tune this exported model (e.g. models/vtgrasp-default.onnx) instead of steps 1-2's")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    w = args.work
    w.mkdir(parents=True, exist_ok=True)
    steps: dict[str, Any] = {}

    base_onnx = args.base if args.base is not None else w / "base.onnx"
    if args.base is None and (not (w / "sim" / "dataset.sqlite").exists() or (w / "sim" / "shards").exists()):
        print(f"1. nominal sim data ({args.sim_scenes} scenes)", file=sys.stderr, flush=True)
        r = _run([*VTGRASP, "collect", "--out", str(w / "sim"), "--scenes", str(args.sim_scenes), "--workers", str(args.workers),
                  "--split", "train", "--objects", ",".join(BASE_FAMILIES), "--no-progress",
                  *(["--resume"] if (w / "sim").exists() else [])], log_file=w / "collect.log")
        steps["collect_s"] = round(r["wall_s"], 1)
    if not base_onnx.exists():
        print("2. base model", file=sys.stderr, flush=True)
        r = _run([*VTGRASP, "train", "--data", str(w / "sim"), "--representation", args.representation, "--view", "crop",
                  "--size", args.size, "--out", str(w / "base"), "--export", str(w / "base.onnx")], log_file=w / "train.log")
        steps["base_train_s"] = round(r["wall_s"], 1)
    from policy.predictor import read_metadata

    base_meta = read_metadata(base_onnx)
    base_test = base_meta["training"].get("test_metrics") or {}
    proxies = {}
    for name, n, seed in (("logs", args.logged, 100000), ("logs-heldout", args.heldout, 200000)):
        proxy_file = w / f"{name}.json"
        if not proxy_file.exists():
            print(f"3. proxy real logs {name} ({n} labelled attempts under the shift)", file=sys.stderr, flush=True)
            proxy = make_proxy_logs(w / name, base_onnx, labelled=n, seed=seed, max_requests=n * 4)
            proxy_file.write_text(json.dumps(proxy, indent=1))
        proxies[name] = json.loads(proxy_file.read_text())
    proxy, held_proxy = proxies["logs"], proxies["logs-heldout"]

    print(f"4. fine-tuning x{args.seeds}", file=sys.stderr, flush=True)
    runs = []
    for seed in range(args.seeds):
        r = _run([*VTGRASP, "finetune", "--logs", str(w / "logs"), "--held-out-logs", str(w / "logs-heldout"),
                  "--base", str(base_onnx), "--out", str(w / f"ft-{seed}"), "--seed", str(seed), "--epochs", str(args.epochs)],
                 log_file=w / f"finetune-{seed}.log")
        res = r["json"]
        runs.append({"seed": seed, "wall_s": r["wall_s"], "peak_rss_mb": r["peak_rss_mb"],
                     "before": res["held_out"]["before"], "after": res["held_out"]["after"], "n": res["split"]["held_out"]["n"],
                     "epochs_run": res["epochs_run"], "load_s": res["wall_s"]["load"], "train_s": res["wall_s"]["finetune"],
                     "trained_on": res["split"]["train"]["n"] + res["split"]["val"]["n"]})
        print(f"  seed {seed}: {r['wall_s']:.1f} s, peak {r['peak_rss_mb']:.0f} MB, held-out error "
              f"{res['held_out']['before']['error_rate']:.3f} -> {res['held_out']['after']['error_rate']:.3f} "
              f"(n={res['split']['held_out']['n']})", file=sys.stderr, flush=True)

    print("5. from scratch on the same logs", file=sys.stderr, flush=True)
    report0 = json.loads((w / "ft-0" / "report.json").read_text())
    enc_file = w / "base_encoder.json"
    enc_file.write_text(json.dumps(base_meta["encoder_config"]))
    r = _run([*VTGRASP, "train", "--data", str(w / "logs"), "--representation", base_meta["encoder_config"]["representation"],
              "--view", base_meta["encoder_config"]["view"], "--encoder-config", str(enc_file), "--out", str(w / "scratch"),
              "--test-data", str(w / "logs-heldout"), "--epochs", str(args.epochs)], log_file=w / "scratch.log")
    scratch = r["json"]["test"]
    scratch_s = r["wall_s"]

    curve = learning_curve(w, base_onnx, [int(x) for x in args.curve.split(",") if x], seeds=args.seeds)

    med = statistics.median
    before = med(x["before"]["error_rate"] for x in runs)
    after = med(x["after"]["error_rate"] for x in runs)
    ft_s = med(x["wall_s"] for x in runs)
    lines = [
        f"base model {base_onnx} on its own sim test split: error {base_test.get('error_rate')}, "
        f"AUC {base_test.get('roc_auc')} (n={base_test.get('n')})",
        *(f"proxy {name}: {p['requests']} requests, {p['labelled']} labelled attempts ({p['positives']} held), "
          f"{p['unlabelled']} unlabelled; the daemon's own judgement after the lift (gripper detection and taxels, the "
          f"robot's automatic label) disagrees with the oracle on "
          f"{p['gripper_detection_disagrees_with_oracle']}" for name, p in proxies.items()),
        f"logged predictions of the base model re-computed from the records: max |difference| "
        f"{report0['base_vs_logged_predictions']['max_abs_diff']} over {report0['base_vs_logged_predictions']['n']}",
        f"held-out session ({runs[0]['n']} attempts; fine-tuned: median over {len(runs)} seeds):",
        f"  base model        error {before:.3f}  balanced acc {med(x['before']['balanced_accuracy'] for x in runs):.3f}"
        f"  AUC {med(x['before']['roc_auc'] or float('nan') for x in runs):.3f}",
        f"  fine-tuned        error {after:.3f}  balanced acc {med(x['after']['balanced_accuracy'] for x in runs):.3f}"
        f"  AUC {med(x['after']['roc_auc'] or float('nan') for x in runs):.3f}",
        f"  from scratch      error {scratch['error_rate']:.3f}  balanced acc {scratch['balanced_accuracy']:.3f}"
        f"  AUC {scratch['roc_auc'] or float('nan'):.3f}",
        f"  always 'held' (base rate) error {med(1 - x['after']['positives'] / x['after']['n'] for x in runs):.3f}",
        f"fine-tuning wall time median {ft_s:.1f} s (loading + encoding {med(x['load_s'] for x in runs):.1f} s), "
        f"peak RSS {max(x['peak_rss_mb'] for x in runs):.0f} MB; from scratch {scratch_s:.1f} s "
        f"(ratio fine-tune / scratch {ft_s / scratch_s:.2f})",
        f"error ratio fine-tuned / base {after / before:.2f}" if before else "base error 0",
        *(f"  {c['n']:4d} logged attempts: fine-tuned {c['finetune']:.3f}  from scratch {c['scratch']:.3f}  (held-out error, "
          f"median of {len(c['finetune_runs'])})" for c in curve),
    ]
    print("\n".join(lines))
    print(json.dumps({
        "finetune_s": round(ft_s, 2),
        "heldout_error_before": round(before, 4),
        "heldout_error_after": round(after, 4),
        "peak_rss_mb": round(max(x["peak_rss_mb"] for x in runs), 1),
        "heldout_n_median": med(x["n"] for x in runs),
        "logged_attempts_finetuned_on": runs[0]["trained_on"],  # train + validation parts of logs/
        "scratch_error": scratch["error_rate"],
        "scratch_s": round(scratch_s, 2),
        "finetune_error_seed0": runs[0]["after"]["error_rate"],
        "runs": [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in x.items() if k not in ("before", "after")}
                 | {"error_before": x["before"]["error_rate"], "error_after": x["after"]["error_rate"]} for x in runs],
        "curve": curve,
        "proxy_logs": proxy,
        "proxy_logs_heldout": held_proxy,
        "base_sim_test_error": base_test.get("error_rate"),
        "representation": base_meta["encoder_config"]["representation"],
        "input_chw": [base_meta["model_config"][k] for k in ("in_channels", "height_px", "width_px")],
        **steps,
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
