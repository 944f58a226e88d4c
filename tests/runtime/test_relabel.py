"""`vtgrasp dataset relabel`: a person corrects the daemon's automatic labels, by attempt id or through pictures; the label
source of every change is "human" and the automatic label stays in the attempt's history."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import cv2
import pytest

from policy.dataset import DatasetReader
from runtime.cli import main
from runtime.commands.dataset import _interactive
from tests.policy.training.test_finetune import write_log


@pytest.fixture
def log(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    return tmp_path / "log", write_log(tmp_path / "log", requests=4, per_request=2, unlabelled_every=4)


def _current(path: Path, aid: int) -> Any:
    with DatasetReader(path) as r:
        return r.attempt(aid).labels, [(h.source.value, h.grasp_success) for h in r.label_history(aid)]


def test_relabel_by_id_keeps_the_automatic_label_in_the_history(log: tuple[Path, dict[str, Any]], capsys) -> None:
    path, truth = log
    a, b = truth["ids"][0], truth["ids"][1]
    was_a = truth["success"][0]
    code = main(["dataset", "relabel", str(path), "--ids", f"{a},{b}", "--success", "no", "--note", "slipped (checked video)",
                 "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert [c["attempt_id"] for c in out["relabelled"]] == [a, b]
    assert out["relabelled"][0]["before"] == {"grasp_success": was_a, "task_success": None, "source": "gripper_detection"}
    labels, history = _current(path, a)
    assert labels.source.value == "human" and labels.grasp_success is False
    assert labels.task_success is False  # a grasp that did not hold did not do its task
    assert "slipped (checked video)" in labels.note and "was gripper_detection" in labels.note
    assert history == [("gripper_detection", was_a), ("human", False)]
    with DatasetReader(path) as r:
        assert r.info().relabelled == 2 and r.info().label_sources.get("human") == 2


def test_relabel_sets_the_task_outcome_and_unknown(log: tuple[Path, dict[str, Any]]) -> None:
    path, truth = log
    a = truth["ids"][2]
    assert main(["dataset", "relabel", str(path), "--ids", str(a), "--success", "yes", "--task-success", "yes"]) == 0
    labels, _ = _current(path, a)
    assert (labels.grasp_success, labels.task_success, labels.source.value) == (True, True, "human")
    assert labels.task is not None
    assert main(["dataset", "relabel", str(path), "--ids", str(a), "--success", "unknown"]) == 0
    labels, history = _current(path, a)
    assert labels.grasp_success is None and len(history) == 3  # now unlabelled for training, its history intact


def test_bad_ids_change_nothing(log: tuple[Path, dict[str, Any]], capsys) -> None:
    path, truth = log
    a = truth["ids"][0]
    assert main(["dataset", "relabel", str(path), "--ids", f"{a},999", "--success", "no"]) == 2
    assert "no attempt 999" in capsys.readouterr().err
    _, history = _current(path, a)
    assert len(history) == 1  # the good id in the same request was not written either
    assert main(["dataset", "relabel", str(path), "--ids", str(a)]) == 2  # no --success
    assert main(["dataset", "relabel", str(path.parent / "missing"), "--ids", "1", "--success", "no"]) == 2


def test_interactive_relabelling_through_pictures(log: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    from policy.dataset import DatasetWriter

    path, truth = log
    answers = iter(["maybe", "y", "n", "s", "u", "q"])  # an unknown answer is asked again
    prompts: list[str] = []
    shown: list[str] = []

    def ask(prompt: str) -> str:
        prompts.append(prompt)
        return next(answers)

    args = argparse.Namespace(dir=str(path), label_source=None, limit=None, pictures=str(tmp_path / "png"), ask_task=False,
                              note="lab check")
    with DatasetReader(path) as reader, DatasetWriter(path, create_missing=False) as writer:
        changes, asked = _interactive(args, reader, writer, ask=ask, show=shown.append)
    ids = truth["ids"]
    assert asked == 5 and len(prompts) == 6
    assert [(c["attempt_id"], c["after"]["grasp_success"]) for c in changes] == [(ids[0], True), (ids[1], False), (ids[3], None)]
    assert _current(path, ids[2])[1] == [("gripper_detection", truth["success"][2])]  # skipped: untouched
    assert len(_current(path, ids[4])[1]) == 1  # quit before it
    pngs = sorted((tmp_path / "png").glob("attempt-*.png"))
    assert [p.name for p in pngs] == [f"attempt-{i:06d}.png" for i in ids[:5]]
    img = cv2.imread(str(pngs[0]))
    assert img is not None and img.shape == (48, 64 + 48, 3)  # the scene, then the zoom on the fingers
    assert str(pngs[0]) in shown[0] and "gripper_detection" in shown[0]
    # only what the selection asks for: human labels are not asked again by default
    answers = iter(["y"] * 20)
    with DatasetReader(path) as reader, DatasetWriter(path, create_missing=False) as writer:
        changes, asked = _interactive(args, reader, writer, ask=ask, show=shown.append)
    assert ids[0] not in {c["attempt_id"] for c in changes} and asked == len(ids) - 3


def test_interactive_stops_cleanly_at_end_of_input(log: tuple[Path, dict[str, Any]], tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    import io
    import sys

    path, truth = log
    monkeypatch.setattr(sys, "stdin", io.StringIO("n\n"))  # one answer, then end of input
    code = main(["dataset", "relabel", str(path), "--interactive", "--pictures", str(tmp_path / "png"), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [c["attempt_id"] for c in out["relabelled"]] == [truth["ids"][0]]
    assert _current(path, truth["ids"][0])[0].grasp_success is False
