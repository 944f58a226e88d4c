"""`vtgrasp dataset info/check/merge` (runtime/commands/dataset.py), through the real CLI entry point."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from policy.dataset import DatasetReader
from runtime.cli import main

from .helpers import column, execute, flip_byte_of, write_scenes

REPO = Path(__file__).resolve().parents[3]


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_info_json_contract(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_scenes(tmp_path, scenes=4, attempts=3)
    rc, out, _ = _run(capsys, "dataset", "info", str(tmp_path), "--json")
    assert rc == 0
    info = json.loads(out)
    with DatasetReader(tmp_path) as r:
        every = list(r.attempts())
    assert info["attempts"] == 12 and info["scenes"] == 4 and info["schema_version"] == 1
    assert info["positives"] == sum(a.labels.grasp_success is True for a in every)
    assert info["negatives"] == sum(a.labels.grasp_success is False for a in every)
    assert set(info["tasks"]) == {a.labels.task for a in every}
    rc, out, _ = _run(capsys, "dataset", "info", str(tmp_path))
    assert rc == 0 and "12 attempts" in out and "positive" in out


def test_check_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_scenes(tmp_path / "ds", scenes=2, attempts=2)
    rc, out, _ = _run(capsys, "dataset", "check", str(tmp_path / "ds"))
    assert rc == 0 and out.startswith("ok")
    db = tmp_path / "ds" / "dataset.sqlite"
    flip_byte_of(db, column(db, "SELECT joint_positions_rad FROM attempts WHERE id = 2"))
    rc, out, _ = _run(capsys, "dataset", "check", str(tmp_path / "ds"))
    assert rc == 1 and "DAMAGED attempts 2 [checksum]" in out
    rc, out, _ = _run(capsys, "dataset", "check", str(tmp_path / "ds"), "--json")
    report = json.loads(out)
    assert rc == 1 and report["ok"] is False and report["problems"][0]["record_id"] == 2
    rc, _, _ = _run(capsys, "dataset", "check", str(tmp_path / "nothing"))
    assert rc == 2
    execute(db, "UPDATE meta SET value = '7' WHERE key = 'schema_version'")
    rc, out, _ = _run(capsys, "dataset", "check", str(tmp_path / "ds"))
    assert rc == 2 and "newer" in out
    rc, _, err = _run(capsys, "dataset", "info", str(tmp_path / "ds"))
    assert rc == 2 and "newer" in err


def test_merge_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_scenes(tmp_path / "ds" / "shards" / "w0", scenes=2, attempts=1, prefix="a")
    write_scenes(tmp_path / "ds" / "shards" / "w1", scenes=2, attempts=1, prefix="b")
    rc, out, _ = _run(capsys, "dataset", "merge", str(tmp_path / "ds"), "--shards", "--json")
    assert rc == 0 and [m["attempts"] for m in json.loads(out)["merged"]] == [2, 2]
    rc, _, _ = _run(capsys, "dataset", "merge", str(tmp_path / "ds"))
    assert rc == 2


def test_the_installed_entry_point(tmp_path: Path) -> None:
    write_scenes(tmp_path, scenes=1, attempts=1)
    out = subprocess.run(
        [sys.executable, "-m", "runtime.cli", "dataset", "info", str(tmp_path), "--json"],
        cwd=REPO, capture_output=True, text=True, timeout=60, check=True,
    )
    assert json.loads(out.stdout)["attempts"] == 1
