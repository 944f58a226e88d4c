"""Crash safety: a writer killed with SIGKILL at a random moment loses at most the record (or scene) in flight."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from policy.dataset import DatasetReader, check_dataset

from .helpers import write_scenes

REPO = Path(__file__).resolve().parents[3]

WRITER = r"""
import sys
import numpy as np
from policy.dataset import DatasetWriter, WriterConfig, synthetic

path, mode, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
rng = np.random.default_rng(seed)
with DatasetWriter(path, WriterConfig(durable=(mode == "attempts"), compression_level=1)) as w:
    if mode == "scenes":  # sim collection: one transaction per scene, skipping completed scenes (--resume)
        done = w.completed_scene_ids()
        for s in range(100000):
            sid = f"s{s:05d}"
            if sid in done:
                continue
            print("begin", sid, flush=True)
            with w.scene(sid, seed=s):
                oid = w.add_observation(synthetic.observation(rng, scene_id=sid, height=96, width=128))
                for _ in range(3):
                    w.add_attempt(synthetic.attempt(rng, oid))
            print("done", sid, flush=True)
    else:  # the robot daemon: every attempt is its own commit
        oid = w.add_observation(synthetic.observation(rng, scene_id=f"real-{seed}", source="real", height=96, width=128))
        for _ in range(100000):
            print("begin", flush=True)
            aid = w.add_attempt(synthetic.attempt(rng, oid))
            print("done", aid, flush=True)
"""


def _kill_after(args: list[str], *, lines: int, rng: np.random.Generator) -> tuple[list[str], bool]:
    """Start the writer, wait for ``lines`` committed records, then SIGKILL it after a random extra delay.

    Returns the records it reported committed, and whether it was killed inside a record (after "begin", before "done").
    """
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert proc.stdout is not None
    done: list[str] = []
    try:
        deadline = time.monotonic() + 60.0
        while len(done) < lines:
            line = proc.stdout.readline()
            if not line:
                raise AssertionError(f"writer exited early: {proc.stderr.read() if proc.stderr else ''}")
            if line.startswith("done"):
                done.append(line.split()[1])
            assert time.monotonic() < deadline, "writer too slow"
        time.sleep(float(rng.uniform(0.0, 0.03)))  # land anywhere inside the next record
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    # lines printed after the ones we counted were committed too
    rest = proc.stdout.read().splitlines()
    done.extend(line.split()[1] for line in rest if line.startswith("done"))
    inside = bool(rest) and rest[-1].startswith("begin")
    return done, inside


def test_sigkill_during_scene_collection_then_resume(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    before: set[str] = set()
    inside = []
    for round_ in range(3):
        printed, mid_record = _kill_after([str(tmp_path), "scenes", str(round_)], lines=int(rng.integers(2, 6)), rng=rng)
        inside.append(mid_record)
        report = check_dataset(tmp_path)
        assert report.ok, report.problems
        with DatasetReader(tmp_path) as r:
            complete = sorted(r.scene_ids())
            new = set(complete) - before
            assert set(printed) <= new
            assert len(new - set(printed)) <= 1  # only the scene in flight may have committed without being reported
            assert complete == [f"s{s:05d}" for s in range(len(complete))]  # resume: no gap, no duplicate
            info = r.info()
            assert info.observations == len(complete) and info.attempts == 3 * len(complete)  # nothing partial
            assert r.skipped == []
        before = set(complete)
    assert any(inside)  # at least one kill landed inside a scene's transaction


def test_sigkill_of_the_daemon_loses_at_most_the_attempt_in_flight(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    for round_ in range(2):
        target = tmp_path / f"d{round_}"
        printed, _ = _kill_after([str(target), "attempts", str(round_)], lines=int(rng.integers(3, 9)), rng=rng)
        report = check_dataset(target)
        assert report.ok, report.problems
        with DatasetReader(target) as r:
            ids = [a.id for a in r.attempts()]
            assert [int(p) for p in printed] == ids[: len(printed)]
            assert len(ids) - len(printed) <= 1
            assert r.skipped == []


MERGER = r"""
import sys
from policy.dataset import merge_datasets
print("start", flush=True)
merge_datasets(sys.argv[1], sys.argv[2:])
print("merged", flush=True)
"""


def test_sigkill_during_a_merge_leaves_the_destination_as_it_was(tmp_path: Path) -> None:
    shard = tmp_path / "shards" / "w0"
    write_scenes(shard, scenes=80, attempts=2, height=96, width=128)
    dest = tmp_path / "dest"
    write_scenes(dest, scenes=2, attempts=1, prefix="d")
    proc = subprocess.Popen(
        [sys.executable, "-c", MERGER, str(dest), str(shard)], cwd=REPO, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert proc.stdout is not None and proc.stdout.readline() == "start\n"
    time.sleep(0.02)  # the merge of 80 scenes takes several times longer than this
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    merged = proc.stdout.read() == "merged\n"
    assert check_dataset(dest).ok
    with DatasetReader(dest) as r:
        n = len(r)
    assert n == (2 + 160 if merged else 2)  # all or nothing
