"""`vtgrasp dataset`: look at and verify grasp datasets (policy.dataset).

    vtgrasp dataset info DIR [--json]          counts, balance, tasks, objects, versions
    vtgrasp dataset check DIR [--json] [--quick]   integrity: exit 0 intact, 1 damaged, 2 cannot be opened as a dataset
    vtgrasp dataset merge DEST SRC... | --shards DEST   merge datasets / a dataset's shards into DEST
    vtgrasp dataset relabel DIR --ids 12,13 --success yes|no|unknown [--task-success ...] [--note TEXT]
    vtgrasp dataset relabel DIR --interactive [--pictures DIR] [--label-source gripper_detection] [--unlabelled]
                                          correct grasp outcomes by hand (label source "human"; the old labels stay
                                          in each attempt's history)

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

    _register_relabel(ds)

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


# ------------------------------------------------------------------------------------------------------------------ relabel
# A person corrects the daemon's automatic labels (gripper object detection and taxels after the lift can be wrong). Each
# correction is a new label row with source "human" whose note names the label it replaces; the replaced row stays in the
# attempt's label history (reader.label_history), so the automatic label and who changed it are never lost.

ANSWERS = {"y": True, "yes": True, "n": False, "no": False, "u": None, "unknown": None}


def _register_relabel(ds: Any) -> None:
    r = ds.add_parser("relabel", help="correct grasp outcomes by attempt id, or interactively through pictures")
    r.add_argument("dir", help="dataset directory (e.g. the daemon's log dir; the daemon may keep logging meanwhile)")
    sel = r.add_mutually_exclusive_group(required=True)
    sel.add_argument("--ids", metavar="ID,ID", help="attempt ids to relabel with --success (see `dataset info`, the daemon's "
                     "logged_attempt_ids)")
    sel.add_argument("--interactive", action="store_true", help="show each attempt's picture and ask for its outcome")
    r.add_argument("--success", choices=("yes", "no", "unknown"), help="grasp success: held through the lift (with --ids)")
    r.add_argument("--task-success", choices=("yes", "no", "unknown"), help="success of the attempt's task (with --ids)")
    r.add_argument("--ask-task", action="store_true", help="interactive: also ask whether the attempt's task succeeded")
    r.add_argument("--note", default="", help="free text stored with the new labels (who, why)")
    r.add_argument("--label-source", choices=("gripper_detection", "sim_oracle", "human", "unlabelled"), action="append",
                   help="interactive: only attempts whose current label comes from here (repeatable; default: all but human)")
    r.add_argument("--limit", type=int, default=None, help="interactive: ask about at most this many attempts")
    r.add_argument("--pictures", metavar="DIR", default=None, help="interactive: where the PNGs go (default: DIR/relabel)")
    r.add_argument("--json", action="store_true", help="print one JSON object with every change")
    r.set_defaults(func=_relabel)


def _tri(text: str | None) -> bool | None:
    return None if text is None else ANSWERS[text]


def _new_labels(current: Any, success: bool | None, task_success: bool | None, *, set_task: bool, note: str) -> Any:
    """The human labels replacing ``current``: same task; a grasp that did not hold did not do its task either."""
    from policy.dataset import Labels, LabelSource

    task = current.task
    if not set_task:
        task_success = current.task_success if success == current.grasp_success else None
    if success is False and task is not None and task_success is None:
        task_success = False
    if task is None:
        task_success = None
    was = f"was {current.source.value}: grasp_success={current.grasp_success}"
    text = f"{note} ({was})" if note else was
    return Labels(grasp_success=success, source=LabelSource.HUMAN, task=task, task_success=task_success, note=text)


def _change(attempt: Any, labels: Any, row: int) -> dict[str, Any]:
    return {"attempt_id": attempt.id, "uid": attempt.uid, "label_row": row,
            "before": {"grasp_success": attempt.labels.grasp_success, "task_success": attempt.labels.task_success,
                       "source": attempt.labels.source.value},
            "after": {"grasp_success": labels.grasp_success, "task_success": labels.task_success, "source": labels.source.value}}


def _relabel(args: argparse.Namespace) -> int:
    from policy.dataset import CorruptRecordError, DatasetError, DatasetReader, DatasetWriter, InvalidRecordError

    try:
        with DatasetReader(args.dir) as reader, DatasetWriter(args.dir, create_missing=False) as writer:
            if args.interactive:
                changes, asked = _interactive(args, reader, writer, ask=_terminal_ask, show=_terminal_show)
            else:
                if args.success is None:
                    return _fail(ValueError("--ids needs --success yes|no|unknown"))
                try:
                    ids = [int(t) for t in args.ids.split(",") if t.strip()]
                except ValueError:
                    return _fail(ValueError(f"--ids must be comma-separated attempt ids, got {args.ids!r}"))
                attempts = [reader.attempt(i) for i in ids]  # all found and intact before anything is written
                changes = []
                with writer.transaction():
                    for a in attempts:
                        labels = _new_labels(a.labels, _tri(args.success), _tri(args.task_success),
                                             set_task=args.task_success is not None, note=args.note)
                        changes.append(_change(a, labels, writer.relabel(a.id, labels)))
                asked = len(ids)
    except KeyError as exc:
        return _fail(ValueError(str(exc).strip("'\"")))
    except (DatasetError, CorruptRecordError, InvalidRecordError, OSError) as exc:
        return _fail(exc)
    if args.json:
        print(json.dumps({"dir": args.dir, "asked": asked, "relabelled": changes}))
    else:
        for c in changes:
            print(f"attempt {c['attempt_id']}: grasp_success {c['before']['grasp_success']} ({c['before']['source']}) -> "
                  f"{c['after']['grasp_success']} (human)")
        print(f"{len(changes)} attempt(s) relabelled in {args.dir}")
    return EXIT_OK


def _interactive(args: argparse.Namespace, reader: Any, writer: Any, *, ask: Any, show: Any) -> tuple[list[dict[str, Any]], int]:
    """Ask about each selected attempt with its picture; ``ask(prompt) -> str`` and ``show(text)`` are the terminal (tests
    pass their own). Every answer is committed at once: quitting, or a crash, keeps what was answered."""
    from pathlib import Path

    from perception.viz import write_png

    sources = set(args.label_source or ("gripper_detection", "sim_oracle", "unlabelled"))
    pictures = Path(args.pictures) if args.pictures else Path(args.dir) / "relabel"
    todo = [a for a in reader.attempts() if a.labels.source.value in sources]
    if args.limit is not None:
        todo = todo[: max(0, args.limit)]
    changes: list[dict[str, Any]] = []
    asked = 0
    for k, a in enumerate(todo, start=1):
        obs = reader.observation(a.observation_id)
        png = write_png(pictures / f"attempt-{a.id:06d}.png", attempt_picture(a, obs))
        lab = a.labels
        show(f"[{k}/{len(todo)}] attempt {a.id} (scene {obs.scene_id}), picture {png}\n"
             f"  now: grasp_success={lab.grasp_success} ({lab.source.value}), task {lab.task or '-'}: {lab.task_success}; "
             f"gripper detected the object: {a.meta.get('object_detected', '?')}, "
             f"taxels in contact after the lift: {a.meta.get('tactile_after_lift_contacts', '?')}")
        answer = _ask(ask, "held through the lift? [y]es [n]o [u]nknown [s]kip [q]uit: ", ("s", "skip", "q", "quit"))
        asked += 1
        if answer in ("q", "quit"):
            break
        if answer in ("s", "skip"):
            continue
        task_answer: str | None = None
        if args.ask_task and lab.task is not None and ANSWERS[answer] is not False:
            task_answer = _ask(ask, f"task {lab.task!r} accomplished? [y]es [n]o [u]nknown: ", ())
        labels = _new_labels(lab, ANSWERS[answer], None if task_answer is None else ANSWERS[task_answer],
                             set_task=task_answer is not None, note=args.note)
        changes.append(_change(a, labels, writer.relabel(a.id, labels)))
    return changes, asked


def _terminal_show(text: str) -> None:
    print(text, file=sys.stderr, flush=True)  # stdout carries only the result


def _terminal_ask(prompt: str) -> str:
    print(prompt, end="", file=sys.stderr, flush=True)
    return input()


def _ask(ask: Any, prompt: str, extra: tuple[str, ...]) -> str:
    while True:
        try:
            answer = str(ask(prompt)).strip().lower()
        except EOFError:  # end of input: stop asking, keep what was answered
            return "q"
        if answer in ANSWERS or answer in extra:
            return answer


def attempt_picture(attempt: Any, observation: Any, *, zoom_px: int = 160) -> Any:
    """What a person needs to judge one attempt: the scene (RGB, else depth) with the taxels where the closed fingers put
    them (red: in contact, grey: free), and a zoom on the fingers; the current labels written above."""
    import cv2
    import numpy as np

    from hal.errors import VtgraspError
    from perception.projection import project_points
    from perception.viz import depth_to_bgr, rgb_to_bgr
    from policy.inputs import SkipAttempt, kinematics_for, taxels_in_camera

    frame = observation.frame
    base = rgb_to_bgr(frame.rgb) if frame.rgb is not None else depth_to_bgr(frame.depth_m, frame.valid)
    img = np.ascontiguousarray(base)
    h, w = img.shape[:2]
    centre = (w // 2, h // 2)
    try:
        pos, _, _ = taxels_in_camera(kinematics_for(attempt), attempt, frame.T_world_camera)
        proj = project_points(pos, frame.intrinsics)
        contact = np.asarray(attempt.tactile.contact, dtype=bool)
        for (u, v), inside, c in zip(proj.pixel, proj.in_image, contact, strict=True):
            if inside:
                cv2.circle(img, (int(u), int(v)), 3 if c else 2, (0, 0, 255) if c else (160, 160, 160), -1 if c else 1,
                           cv2.LINE_AA)
        if proj.in_image.any():
            cu, cv = proj.pixel[proj.in_image].mean(axis=0)
            centre = (int(cu), int(cv))
    except (VtgraspError, SkipAttempt, ValueError, KeyError) as exc:  # a record the kinematics cannot place: the scene alone still helps
        cv2.putText(img, f"taxels not drawn: {exc}"[:80], (5, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 255), 1)
    half = min(zoom_px, h, w) // 2
    x0 = int(np.clip(centre[0] - half, 0, w - 2 * half))
    y0 = int(np.clip(centre[1] - half, 0, h - 2 * half))
    zoom = cv2.resize(img[y0 : y0 + 2 * half, x0 : x0 + 2 * half], (h, h), interpolation=cv2.INTER_NEAREST)
    cv2.rectangle(img, (x0, y0), (x0 + 2 * half, y0 + 2 * half), (0, 255, 255), 1)
    out = np.concatenate([img, zoom], axis=1)
    lab = attempt.labels
    text = (f"attempt {attempt.id}  grasp_success={lab.grasp_success} ({lab.source.value})  task {lab.task or '-'}: "
            f"{lab.task_success}  contacts {int(np.sum(attempt.tactile.contact))}/{len(attempt.tactile.contact)}")
    cv2.rectangle(out, (0, 0), (out.shape[1], 22), (0, 0, 0), -1)
    cv2.putText(out, text, (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
