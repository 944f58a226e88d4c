"""`vtgrasp experiment`: the paper's comparisons, as commands anyone can rerun (needs the training extra: torch).

    vtgrasp experiment representations --data DIR --out REPORT.md [--representations none,constant,z,thickness,normal,pressure]
                                       [--views full,crop] [--task-channel off,on] [--group-by family]
                                       [--test-groups ... | --test-data HELD_OUT_DIR] [--seeds 0,1,2]
    vtgrasp experiment dexnet --data DEXNET_DIR --out REPORT.md [--max-files N] [--max-datapoints N]

``representations`` trains depth-only ("none") and every tactile representation, for each view and with and without the task
channel, all on the same held-out groups (object families by default: chosen once by the seed, ``--test-groups``, or every
attempt of a second dataset of other families, ``--test-data``), and
writes a markdown report: the command, the data, a table of test metrics with each representation's error relative to
depth-only (same view and task setting), the best depth+touch ratio against the paper's claim (<= 0.8), per setting and
overall (against the best depth-only run of any view), and one error-vs-steps plot per view and task setting (SVG, beside
the report). ``--seeds`` trains every configuration once per seed and reports means (and the claim per seed).
Checkpoints go to ``--runs``; all numbers also to REPORT.json.

The report is one section ("## Tactile representations") between two HTML comment markers: when REPORT.md exists, only
that section is replaced (or appended when the file has none), so a shared results file (docs/results.md) keeps the
sections other people write.

``dexnet`` is the paper's preliminary result on the Dex-Net 2.0 tensors (policy.training.dexnet): depth vs depth + simulated touch.

Exit codes: 0 done; 2 bad usage or unreadable data.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from runtime.commands.train import (
    REPRESENTATIONS,
    add_encoder_arguments,
    add_training_arguments,
    cli_record,
    encoder_config_from_args,
    load_with_test_data,
    progress_printer,
    task_map_source_from_args,
    train_config_from_args,
)

EXIT_OK = 0
EXIT_USAGE = 2
PAPER_RATIO = 0.8  # the paper's claim as the issue states it: best depth+touch error <= 0.8 x depth-only error
# the task channel: off, filled from the ground-truth maps stored with the data ("on"), or from the task-map model's
# prediction on each stored depth frame ("predicted": what the robot has)
TASK_SETTINGS = ("off", "on", "predicted")
_SUFFIX = {"off": "", "on": "-task", "predicted": "-task-predicted"}
_TITLE = {"off": "", "on": ", task channel", "predicted": ", task channel from predicted maps"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="rerunnable experiments: tactile representations, Dex-Net depth vs touch")
    ex = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")

    rep = ex.add_parser("representations", help="depth-only vs every tactile representation on held-out groups")
    add_training_arguments(rep)
    add_encoder_arguments(rep, single=False)
    rep.set_defaults(group_by="family", test_fraction=0.25)
    rep.add_argument("--representations", default=",".join(REPRESENTATIONS), help="comma-separated; 'none' is depth only")
    rep.add_argument("--views", default="full,crop", help="comma-separated: full, crop")
    rep.add_argument("--task-channel", default="off,on",
                     help="comma-separated: off, on (the ground-truth maps stored with the data), predicted (the task-map "
                          "model's maps on each stored depth frame, what a robot has; --task-map-model)")
    rep.add_argument("--out", required=True, metavar="REPORT.md", help="markdown report (plots and REPORT.json beside it)")
    rep.add_argument("--runs", metavar="DIR", default="runs/experiment-representations", help="checkpoints of every run")
    rep.add_argument("--seeds", metavar="S1,S2",
                     help="train every configuration once per seed (split, initialisation, batch order) and report means; "
                          "default: --seed alone")
    rep.set_defaults(func=_representations)

    dex = ex.add_parser("dexnet", help="Dex-Net 2.0 tensors: depth vs depth + simulated touch (the paper's Fig. 6)")
    dex.add_argument("--data", required=True, metavar="DIR", help="folder of depth_ims_tf_table_*.npz, hand_poses_*.npz, ...")
    dex.add_argument("--out", required=True, metavar="REPORT.md")
    dex.add_argument("--runs", metavar="DIR", default="runs/experiment-dexnet")
    dex.add_argument("--metric", default="robust_ferrari_canny", help="metric file prefix that gives the labels")
    dex.add_argument("--threshold", type=float, default=0.002, help="label = metric > threshold")
    dex.add_argument("--max-files", type=int)
    dex.add_argument("--max-datapoints", type=int)
    for name, kw in (("--seed", {"type": int, "default": 0}), ("--epochs", {"type": int, "default": 20}),
                     ("--patience", {"type": int, "default": 4}), ("--batch-size", {"type": int, "default": 128}),
                     ("--lr", {"type": float, "default": 1e-3}), ("--evals-per-epoch", {"type": int, "default": 4}),
                     ("--val-fraction", {"type": float, "default": 0.1}), ("--test-fraction", {"type": float, "default": 0.2}),
                     ("--threads", {"type": int, "default": 1}), ("--model", {"default": None})):
        dex.add_argument(name, **kw)  # type: ignore[arg-type]
    dex.set_defaults(func=_dexnet)

    p.set_defaults(func=lambda args: (p.print_help(), EXIT_USAGE)[1])


def _fmt(v: Any, digits: int = 4) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _csv(text: str, allowed: tuple[str, ...], name: str) -> list[str]:
    from hal.errors import ConfigError

    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in allowed]
    if bad or not items:
        raise ConfigError(name, f"must be a comma-separated subset of {list(allowed)}, got {text!r}")
    return items


def _command_line(args: argparse.Namespace, sub: str) -> str:
    parts = ["vtgrasp", "experiment", sub]
    for key, value in sorted(cli_record(args).items()):
        if key in ("experiment", "command", "verbose") or value is None or value is False:
            continue
        flag = "--" + key.replace("_", "-")
        parts += [flag] if value is True else [flag, str(value)]
    return shlex.join(parts)


def _representations(args: argparse.Namespace) -> int:
    from policy.dataset import DatasetError
    from policy.inputs import load_training_data, split_by_group
    from policy.metrics import json_safe, write_error_plot
    from policy.training.train import train_model

    reps = _csv(args.representations, REPRESENTATIONS, "representations")
    views = _csv(args.views, ("full", "crop"), "views")
    task_settings = _csv(args.task_channel, TASK_SETTINGS, "task_channel")
    cfg = train_config_from_args(args)
    out = Path(args.out)
    plots = out.parent / f"{out.stem}_plots"
    runs = Path(args.runs)
    t0 = time.monotonic()

    # One set of held-out groups for every run, so all rows are measured on the same objects.
    test_families: list[str] | None = None
    if args.test_data:
        # every attempt of the second dataset is a test sample (load_with_test_data checks it shares no group with --data)
        base = encoder_config_from_args(args, representation="none", view=views[0], task_channel=False)
        try:
            held = {g: load_training_data(args.test_data, base, group_by=g, task=args.task_filter,
                                          max_attempts=args.max_attempts).groups.astype(str)
                    for g in dict.fromkeys((args.group_by, "family"))}
        except DatasetError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        test_groups = sorted(set(held[args.group_by].tolist()))
        test_families = sorted({g.split(":", 1)[1] for g in held["family"].tolist() if g.startswith("family:")})
    elif args.test_groups:
        test_groups = sorted(g for g in args.test_groups.split(",") if g)
    else:
        base = encoder_config_from_args(args, representation="none", view=views[0], task_channel=False)
        try:
            probe = load_training_data(args.data, base, group_by=args.group_by, task=args.task_filter, max_attempts=args.max_attempts)
        except DatasetError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        split = split_by_group(probe.groups, val_fraction=cfg.val_fraction, test_fraction=cfg.test_fraction, seed=cfg.seed)
        test_groups = list(split.test_groups)
    print(f"held-out {args.group_by} groups: {', '.join(test_groups)}", file=sys.stderr, flush=True)

    seeds = [int(x) for x in args.seeds.split(",") if x.strip()] if args.seeds else [cfg.seed]
    if not seeds:
        from hal.errors import ConfigError

        raise ConfigError("seeds", f"must be a comma-separated list of integers, got {args.seeds!r}")
    # the task-map model of the predicted setting, opened (and checked) once, before any run
    predicted_maps = task_map_source_from_args(args) if "predicted" in task_settings else None
    rows: list[dict[str, Any]] = []
    curves: dict[tuple[str, str], dict[str, list[tuple[float, float]]]] = {}
    for view in views:
        for setting in task_settings:
            task = setting != "off"
            for rep in reps:
                name = f"{view}-{rep}{_SUFFIX[setting]}"
                enc = encoder_config_from_args(args, representation=rep, view=view, task_channel=task)
                print(f"== {name}: encoding", file=sys.stderr, flush=True)
                maps = predicted_maps if setting == "predicted" else None
                try:
                    data, run_test_groups = load_with_test_data(args, enc, task_maps=maps) if args.test_data else (
                        load_training_data(args.data, enc, group_by=args.group_by, task=args.task_filter,
                                           max_attempts=args.max_attempts, task_maps=maps), None)
                except DatasetError as exc:
                    print(f"error: {exc}", file=sys.stderr)
                    return EXIT_USAGE
                data.source = {**data.source, "command": "experiment representations", "run": name}
                present = sorted(set(run_test_groups if run_test_groups is not None else test_groups)
                                 & set(data.groups.astype(str).tolist()))
                per_seed = []
                for seed in seeds:
                    run_dir = runs / name if len(seeds) == 1 else runs / name / f"seed-{seed}"
                    tag = name if len(seeds) == 1 else f"{name} seed {seed}"
                    res = train_model(data, config=dataclasses.replace(cfg, seed=seed), out_dir=run_dir,
                                      test_groups=present, progress=progress_printer(f"[{tag}] ", total_epochs=cfg.max_epochs))
                    tr = res.metadata["training"]
                    test = tr["test_metrics"] or {}
                    per_seed.append({
                        "seed": seed, "n_train": tr["split"]["train"]["n"], "n_test": test.get("n"),
                        "error_rate": test.get("error_rate"), "balanced_accuracy": test.get("balanced_accuracy"),
                        "roc_auc": test.get("roc_auc"), "calibration_error": test.get("calibration_error"),
                        "task_error_rate": (test.get("task_success") or {}).get("error_rate"),
                        "best_step": tr["best_step"], "wall_s": tr["wall_s"], "checkpoint": str(run_dir),
                    })
                    if seed == seeds[0]:
                        curves.setdefault((view, setting), {})[rep] = [(float(h["step"]), float(h["val_error_rate"]))
                                                                    for h in res.history]
                row: dict[str, Any] = {"run": name, "view": view, "task_channel": task, "task_setting": setting,
                                       "task_maps": data.source.get("task_maps"), "representation": rep,
                                       "channels": list(data.channel_names), "n_train": per_seed[0]["n_train"],
                                       "n_test": per_seed[0]["n_test"], "seeds": per_seed}
                for key in ("error_rate", "balanced_accuracy", "roc_auc", "calibration_error", "task_error_rate"):
                    row[key] = _mean(s[key] for s in per_seed)
                row["error_rate_sd"] = _sd([s["error_rate"] for s in per_seed])
                row["wall_s"] = round(sum(s["wall_s"] for s in per_seed), 2)
                row["checkpoint"] = per_seed[0]["checkpoint"]
                rows.append(row)
    # Ratios to depth-only within each (view, task) setting (mean errors over the seeds; per seed in "ratios"); the claim is
    # judged on the best depth+touch run per setting, and overall (per task setting) against the best depth-only run of any
    # view: a full-view depth image is the scene before the grasp, the same for every attempt on it, so only the crop view
    # shows a depth-only network where the grasp is.
    verdicts = []
    for view in views:
        for setting in task_settings:
            same = [r for r in rows if r["view"] == view and r["task_setting"] == setting]
            depth = next((r for r in same if r["representation"] == "none"), None)
            for r in same:
                r["ratio_to_depth"] = (r["error_rate"] / depth["error_rate"]) if depth and depth["error_rate"] else None
                r["ratios"] = _paired_ratios(r, depth)
            touch = [r for r in same if r["representation"] != "none" and r["error_rate"] is not None]
            if depth is not None and touch:
                verdicts.append({"view": view, "task_channel": setting != "off", "task_setting": setting,
                                 **_verdict(depth, touch)})
    overall = []
    for setting in task_settings:
        same = [r for r in rows if r["task_setting"] == setting and r["error_rate"] is not None]
        depths = [r for r in same if r["representation"] == "none"]
        touch = [r for r in same if r["representation"] != "none"]
        if depths and touch:
            depth = min(depths, key=lambda r: r["error_rate"])
            overall.append({"task_channel": setting != "off", "task_setting": setting, "depth_view": depth["view"],
                            **_verdict(depth, touch)})
    plot_files = {}
    for (view, setting), cs in curves.items():
        label = f"{view}{_SUFFIX[setting].replace('-', '_')}"
        plot_files[label] = write_error_plot(plots / f"error_vs_steps_{label}.svg", cs,
                                             title=f"validation error vs steps: {view} view{_TITLE[setting]}")
    results = {"command": _command_line(args, "representations"), "data": str(args.data), "test_data": args.test_data,
               "test_families": test_families, "group_by": args.group_by, "seeds": seeds,
               "test_groups": test_groups, "train_config": cfg.to_dict(), "rows": rows, "verdicts": verdicts,
               "overall": overall, "wall_s": round(time.monotonic() - t0, 1),
               "plots": {k: str(v) for k, v in plot_files.items()}}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(json_safe(results), indent=1), encoding="utf-8")
    section = _report(results, out, plot_files)
    previous = out.read_text(encoding="utf-8") if out.is_file() else None
    out.write_text(merge_section(previous, section, title="Results"), encoding="utf-8")
    summary = {"report": str(out), "rows": len(rows), "verdicts": verdicts, "overall": overall, "wall_s": results["wall_s"]}
    print(json.dumps(json_safe(summary)))
    return EXIT_OK


def _mean(values: Any) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return sum(vals) / len(vals) if vals else None


def _sd(values: list[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    if len(vals) < 2:
        return None
    m = sum(vals) / len(vals)
    return (sum((v - m) ** 2 for v in vals) / (len(vals) - 1)) ** 0.5


def _paired_ratios(row: dict[str, Any], depth: dict[str, Any] | None) -> list[float | None]:
    """Per seed: this row's error over the depth-only error of the same seed (same split, same initialisation seed)."""
    if depth is None:
        return []
    by_seed = {s["seed"]: s["error_rate"] for s in depth["seeds"]}
    return [(s["error_rate"] / by_seed[s["seed"]]) if s["error_rate"] is not None and by_seed.get(s["seed"]) else None
            for s in row["seeds"]]


def _verdict(depth: dict[str, Any], touch: list[dict[str, Any]]) -> dict[str, Any]:
    best = min(touch, key=lambda r: r["error_rate"])
    ratio = best["error_rate"] / depth["error_rate"] if depth["error_rate"] else None
    paired = [r for r in _paired_ratios(best, depth) if r is not None]
    return {"best": best["representation"], "best_view": best["view"], "ratio": ratio, "depth_error": depth["error_rate"],
            "best_error": best["error_rate"], "holds": ratio is not None and ratio <= PAPER_RATIO,
            "seeds_holding": sum(r <= PAPER_RATIO for r in paired), "seeds": len(paired)}


SECTION_BEGIN = "<!-- BEGIN vtgrasp experiment representations (generated: rerun the command below to update) -->"
SECTION_END = "<!-- END vtgrasp experiment representations -->"


def merge_section(previous: str | None, section: str, *, title: str) -> str:
    """``previous`` (the report file's text, or None) with the generated section replaced, or appended when it has none,
    so other sections of a shared results file are kept. A new file gets a ``# title`` heading."""
    block = f"{SECTION_BEGIN}\n{section.rstrip()}\n{SECTION_END}\n"
    if previous is None or not previous.strip():
        return f"# {title}\n\n{block}"
    if SECTION_BEGIN in previous and SECTION_END in previous.split(SECTION_BEGIN, 1)[1]:
        head, rest = previous.split(SECTION_BEGIN, 1)
        tail = rest.split(SECTION_END, 1)[1].lstrip("\n")
        return head + block + ("\n" + tail if tail else "")
    return previous.rstrip() + "\n\n" + block


def _setting_cell(r: dict[str, Any]) -> str:
    """off / on / predicted (reports from before the predicted setting have only the task_channel bool)."""
    return str(r.get("task_setting") or ("on" if r["task_channel"] else "off"))


def _err(r: dict[str, Any]) -> str:
    sd = r.get("error_rate_sd")
    return _fmt(r["error_rate"]) + ("" if sd is None else f" ± {sd:.4f}")


def _report(results: dict[str, Any], out: Path, plot_files: dict[str, Path]) -> str:
    seeds = results.get("seeds") or [results["train_config"]["seed"]]
    multi = len(seeds) > 1
    lines = [
        "## Tactile representations",
        "",
        "Depth only vs depth + touch, every tactile representation. Generated by:",
        "",
        "```",
        results["command"],
        "```",
        "",
        (f"Data: `{results['data']}` (training and validation, split by {results['group_by']}); test: every attempt of "
         f"`{results['test_data']}`, object families {', '.join(results.get('test_families') or [])} "
         f"({len(results['test_groups'])} {results['group_by']} groups), none of them in training or validation."
         if results.get("test_data") else
         f"Data: `{results['data']}`. Split by {results['group_by']}; held-out test groups (never in training or validation): "
         f"{', '.join(results['test_groups'])}.")
        + (f" Seeds {', '.join(str(s) for s in seeds)} (split, initialisation, batch order): the metrics are means over the "
           "seeds, `±` their standard deviation." if multi else f" Seed {seeds[0]}.")
        + f" Wall time {results['wall_s']} s.",
        "",
        "| view | task channel | representation | channels | n train | n test | test error | ratio to depth only | "
        "balanced acc. | ROC AUC | calibration err. | task error |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        lines.append(
            f"| {r['view']} | {_setting_cell(r)} | {r['representation']} | {len(r['channels'])} | "
            f"{r['n_train']} | {r['n_test']} | {_err(r)} | {_fmt(r.get('ratio_to_depth'), 3)} | "
            f"{_fmt(r['balanced_accuracy'])} | {_fmt(r['roc_auc'], 3)} | {_fmt(r['calibration_error'])} | "
            f"{_fmt(r['task_error_rate'])} |"
        )

    def seeds_note(v: dict[str, Any]) -> str:
        return f" (per seed: holds in {v['seeds_holding']} of {v['seeds']})" if multi and v.get("seeds") else ""

    lines += ["", f"### The paper's claim (best depth+touch error <= {PAPER_RATIO} x depth-only error)", ""]
    for v in results.get("overall") or []:
        lines.append(
            f"- **Overall**, task channel {_setting_cell(v)}: best touch run **{v['best']}** "
            f"({v['best_view']} view), error {_fmt(v['best_error'])} vs the best depth-only run ({v['depth_view']} view) "
            f"{_fmt(v['depth_error'])}, ratio {_fmt(v['ratio'], 3)}: {'holds' if v['holds'] else 'does not hold'}"
            f"{seeds_note(v)}."
        )
    for v in results["verdicts"]:
        lines.append(
            f"- {v['view']} view, task channel {_setting_cell(v)}: best touch representation "
            f"**{v['best']}**, error {_fmt(v['best_error'])} vs depth only {_fmt(v['depth_error'])}, ratio "
            f"{_fmt(v['ratio'], 3)}: {'holds' if v['holds'] else 'does not hold'}{seeds_note(v)}."
        )
    lines += ["", "### Validation error against training steps (cf. the paper's Fig. 6)", ""]
    if multi:
        lines += [f"Curves of seed {seeds[0]}.", ""]
    for label, path in plot_files.items():
        lines.append(f"![{label}]({path.relative_to(out.parent).as_posix()})")
        lines.append("")
    return "\n".join(lines) + "\n"


def _dexnet(args: argparse.Namespace) -> int:
    from policy.metrics import json_safe
    from policy.training.dexnet import DexNetConfig, compare_depth_vs_touch, load_dexnet, summary_table

    cfg = train_config_from_args(args)
    data = load_dexnet(args.data, DexNetConfig(metric=args.metric, threshold=args.threshold, max_files=args.max_files,
                                               max_datapoints=args.max_datapoints))
    print(f"{len(data)} datapoints ({int(data.labels.sum())} positive), {len(set(data.groups.tolist()))} groups by "
          f"{data.group_source}", file=sys.stderr, flush=True)
    printers = {name: progress_printer(f"[{name}] ", total_epochs=cfg.max_epochs) for name in ("depth", "depth+touch")}
    res = compare_depth_vs_touch(data, train_config=cfg, out_dir=args.runs, progress=lambda name, p: printers[name](p))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res["command"] = _command_line(args, "dexnet")
    out.with_suffix(".json").write_text(json.dumps(json_safe(res), indent=1), encoding="utf-8")
    split_note = ("by object (object_labels files)" if data.group_source == "object_labels"
                  else "by file number (no object_labels files: nearly, not strictly, by object)")
    text = "\n".join([
        "# Dex-Net 2.0: depth vs depth + simulated touch", "", "Generated by:", "", "```", res["command"], "```", "",
        f"{len(data)} datapoints, split {split_note}. Contacts: first crossing of the jaw plane along the grasp axis, as "
        "constant-peak blobs (policy.training.dexnet).", "", summary_table(res),
        f"![error vs steps]({Path(os.path.relpath(res['plot'], out.parent)).as_posix()})", "",
    ])
    out.write_text(text, encoding="utf-8")
    print(json.dumps(json_safe({"report": str(out), "error_ratio": res["error_ratio"],
                                "depth": (res["depth"]["test"] or {}).get("error_rate"),
                                "depth+touch": (res["depth+touch"]["test"] or {}).get("error_rate")})))
    return EXIT_OK
