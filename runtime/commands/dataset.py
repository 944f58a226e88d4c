"""`vtgrasp dataset`: look at and verify grasp datasets (policy.dataset).

    vtgrasp dataset info DIR [--json]          counts, balance, tasks, objects, versions
    vtgrasp dataset check DIR [--json] [--quick]   integrity: exit 0 intact, 1 damaged, 2 cannot be opened as a dataset
    vtgrasp dataset merge DEST SRC... | --shards DEST   merge datasets / a dataset's shards into DEST

Exit codes: 0 success; 1 damage found (check); 2 not a dataset, unreadable, newer schema, or bad usage.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

EXIT_OK = 0
EXIT_DAMAGED = 1
EXIT_UNUSABLE = 2


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="inspect, check and merge grasp datasets")
    ds = p.add_subparsers(dest="dataset_command", metavar="ACTION")

    info = ds.add_parser("info", help="counts, label balance, tasks, objects and versions of a dataset")
    info.add_argument("dir", help="dataset directory")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=_info)

    check = ds.add_parser("check", help="verify every record; exit non-zero on damage")
    check.add_argument("dir", help="dataset directory")
    check.add_argument("--json", action="store_true", help="print one JSON object")
    check.add_argument("--quick", action="store_true", help="SQLite quick_check instead of the full integrity_check")
    check.set_defaults(func=_check)

    merge = ds.add_parser("merge", help="merge datasets (or DEST's own shards) into DEST without duplicates")
    merge.add_argument("dest", help="destination dataset directory (created when missing)")
    merge.add_argument("sources", nargs="*", help="source dataset directories")
    merge.add_argument("--shards", action="store_true", help="merge every shard under DEST/shards/")
    merge.add_argument("--json", action="store_true", help="print one JSON object")
    merge.set_defaults(func=_merge)

    def usage(args: argparse.Namespace) -> int:
        p.print_help()
        return EXIT_UNUSABLE

    p.set_defaults(func=usage)


def _fail(exc: Exception) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return EXIT_UNUSABLE


def _info(args: argparse.Namespace) -> int:
    from policy.dataset import DatasetError, DatasetReader

    try:
        with DatasetReader(args.dir) as r:
            info = r.info().to_dict()
    except DatasetError as exc:
        return _fail(exc)
    if args.json:
        print(json.dumps(info))
        return EXIT_OK
    _print_info(info)
    return EXIT_OK


def _pct(n: int, total: int) -> str:
    return f"{100.0 * n / total:.1f}%" if total else "-"


def _print_info(i: dict[str, Any]) -> None:
    labelled = i["positives"] + i["negatives"]
    print(f"dataset   {i['path']}  (schema v{i['schema_version']}, {i['size_bytes'] / 1e6:.1f} MB, created by {i['created_by']})")
    print(f"scenes    {i['scenes']} with observations; {i['scenes_complete']} complete, {i['scenes_failed']} failed")
    print(f"records   {i['observations']} observations, {i['attempts']} attempts ({i['relabelled']} relabelled)")
    print(
        f"labels    {i['positives']} positive ({_pct(i['positives'], labelled)}), {i['negatives']} negative, "
        f"{i['unlabelled']} unlabelled; sources {i['label_sources']}"
    )
    for task, t in i["tasks"].items():
        rate = _pct(t["task_success"], t["task_success"] + t["task_failure"])
        print(f"  task {task:10s} {t['attempts']:6d} attempts, task success {rate}")
    print(f"objects   {i['objects']} distinct; families {i['object_families']}")
    print(f"sources   {i['sources']}; taxel layouts {i['layouts']}")
    print(f"versions  software {i['software_versions']}; models {i['model_versions'] or '-'}; {i['encoder_configs']} encoder config(s)")


def _check(args: argparse.Namespace) -> int:
    from policy.dataset import check_dataset

    report = check_dataset(args.dir, quick=args.quick)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        checked = ", ".join(f"{n} {t}" for t, n in report.rows_checked.items())
        for p in report.problems:
            where = f"{p.table} {p.record_id}" if p.record_id is not None else p.table
            print(f"DAMAGED {where} [{p.kind}]: {p.message}")
        print(f"{'ok' if report.ok else f'{len(report.problems)} problem(s)'}: {report.path} ({checked or 'nothing readable'})")
    if report.ok:
        return EXIT_OK
    unopenable = any(p.kind in ("open", "schema") for p in report.problems)
    return EXIT_UNUSABLE if unopenable else EXIT_DAMAGED


def _merge(args: argparse.Namespace) -> int:
    from policy.dataset import DatasetError, merge_datasets, merge_shards

    if bool(args.sources) == bool(args.shards):
        return _fail(ValueError("give either source directories or --shards"))
    try:
        reports = merge_shards(args.dest) if args.shards else merge_datasets(args.dest, list(args.sources))
    except DatasetError as exc:
        return _fail(exc)
    out = [r.to_dict() for r in reports]
    if args.json:
        print(json.dumps({"dest": args.dest, "merged": out}))
    else:
        for r in out:
            print(
                f"{r['source']}: +{r['observations']} observations, +{r['attempts']} attempts, +{r['scenes']} scenes; "
                f"{len(r['duplicate_scenes'])} duplicate scenes and {r['duplicate_records']} duplicate records skipped, "
                f"{len(r['corrupt'])} corrupt rows left behind"
            )
    return EXIT_OK
