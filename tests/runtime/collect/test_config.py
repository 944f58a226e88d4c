"""Collection configs, scene ids and seeds, the good/poor pick order, the output pinning of resume, and the progress maths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hal.errors import ConfigError
from runtime.collect import CollectConfig, PoolConfig, RayConfig, ResumeError
from runtime.collect.config import CONFIG_FILE
from runtime.collect.driver import prepare_output, read_stored_config
from runtime.collect.progress import CollectionBar, Progress, bar_postfix, format_duration
from runtime.collect.scene import pick_order, scene_id, scene_seed, scene_tasks


def test_config_round_trip_and_validation() -> None:
    c = CollectConfig(scenes=5, grasps_per_scene=3, seed=7, families=("mug", "box"))
    assert CollectConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    for bad in ({"scenes": -1}, {"scenes": 1, "grasps_per_scene": 0}, {"scenes": 1, "families": ("teapot",)},
                {"scenes": 1, "families": ()}, {"scenes": 1, "tasks": ("juggle",)}, {"scenes": 1, "good_fraction": 1.5},
                {"scenes": 1, "poor_backoff_m": (0.05, 0.02)}, {"scenes": 1, "families": ("mug", "mug")}):
        with pytest.raises(ConfigError):
            CollectConfig(**bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="bogus"):
        CollectConfig.from_dict({"scenes": 1, "bogus": 2})
    with pytest.raises(ConfigError):
        PoolConfig(workers=-1)
    with pytest.raises(ConfigError):
        RayConfig(scenes_per_task=0)
    # only `scenes` may differ on resume
    assert CollectConfig(scenes=5).differences(CollectConfig(scenes=50)) == {}
    assert set(CollectConfig(scenes=5, seed=1).differences(CollectConfig(scenes=5, seed=2))) == {"seed"}


def test_scene_ids_and_seeds_are_stable_and_distinct() -> None:
    tasks = scene_tasks(CollectConfig(scenes=200, seed=3))
    assert [t.index for t in tasks] == list(range(200))
    assert len({t.scene_id for t in tasks}) == 200 and len({t.seed for t in tasks}) == 200
    assert tasks[42].scene_id == scene_id(3, 42) == "seed3-s000042"
    assert tasks[42].seed == scene_seed(3, 42) != scene_seed(4, 42)
    assert scene_tasks(CollectConfig(scenes=200, seed=3)) == tasks
    assert all(0 <= t.seed < 2**31 for t in tasks)


@pytest.mark.parametrize("n", [0, 1, 2, 5, 24])
@pytest.mark.parametrize("fraction", [0.0, 0.5, 1.0])
def test_pick_order(n: int, fraction: float) -> None:
    slots = 8
    picks = pick_order(n, slots, fraction, np.random.default_rng(0))
    ranks = [r for r, _ in picks]
    assert len(picks) == min(n, slots) and len(set(ranks)) == len(ranks) and all(0 <= r < n for r in ranks)
    good = [r for r, k in picks if k == "good"]
    poor = [r for r, k in picks if k == "poor"]
    assert good == sorted(good)  # the good pool is taken best first
    if good and poor:
        assert max(good) < min(poor)  # good picks come from the better half, poor ones from the worse half
    if n >= 4 and fraction == 0.5:
        assert [k for _, k in picks[:4]] == ["good", "poor", "good", "poor"]


def test_prepare_output_pins_the_config(tmp_path) -> None:
    out = tmp_path / "ds"
    prepare_output(out, CollectConfig(scenes=3, seed=1), resume=False)
    assert read_stored_config(out) == CollectConfig(scenes=3, seed=1)
    with pytest.raises(ResumeError, match="already holds a collection"):
        prepare_output(out, CollectConfig(scenes=3, seed=1), resume=False)
    with pytest.raises(ResumeError, match="seed"):
        prepare_output(out, CollectConfig(scenes=3, seed=2), resume=True)
    prepare_output(out, CollectConfig(scenes=9, seed=1), resume=True)  # more scenes is fine
    assert json.loads((out / CONFIG_FILE).read_text())["scenes"] == 9
    prepare_output(out, CollectConfig(scenes=4, seed=1), resume=True)  # fewer never shrinks the record
    assert json.loads((out / CONFIG_FILE).read_text())["scenes"] == 9
    other = tmp_path / "foreign"
    other.mkdir()
    (other / "dataset.sqlite").write_bytes(b"")
    with pytest.raises(ResumeError, match="not made by"):
        prepare_output(other, CollectConfig(scenes=1), resume=True)


def test_progress_rate_eta_and_bar() -> None:
    p = Progress(scenes_total=10, scenes_done=2, now=100.0)
    s = p.state(in_flight=2, workers_ready=2, now=101.0)
    assert s.grasps_per_s is None and s.eta_s is None and s.fraction == pytest.approx(0.2)
    for k in range(4):  # one scene of 3 grasps (1 positive) every 2 s
        p.scene_finished(grasps=3, positives=1, now=102.0 + 2 * k)
    p.scene_finished(grasps=0, positives=0, failed=True, now=110.0)
    s = p.state(in_flight=1, workers_ready=2, now=110.0)
    assert (s.scenes_done, s.scenes_failed, s.grasps, s.positives, s.negatives) == (6, 1, 12, 4, 8)
    assert s.grasps_per_s == pytest.approx(12 / 10.0)
    assert s.eta_s == pytest.approx(3 / (5 / 10.0))
    line = bar_postfix(s)
    assert "12 grasps (33% +)" in line and "1.20 grasps/s" in line and "1 failed" in line and "1 in flight" in line
    late = p.state(in_flight=0, workers_ready=2, now=110.0 + 61.0)  # nothing finished in the last minute
    assert late.grasps_per_s == 0.0 and late.eta_s is None  # stalled: no rate, no ETA
    assert format_duration(3725) == "1:02:05" and format_duration(None) == "--:--"


def test_the_collection_bar_draws_on_a_terminal_only() -> None:
    import io

    p = Progress(scenes_total=10, scenes_done=2, now=100.0)
    p.scene_finished(grasps=3, positives=1, now=102.0)
    quiet, drawn = io.StringIO(), io.StringIO()  # a StringIO is no terminal: the default stays quiet (CI logs)
    for stream, enabled in ((quiet, None), (drawn, True)):
        bar = CollectionBar(stream, enabled=enabled)
        bar(p.state(in_flight=1, workers_ready=2, now=103.0))
        bar.end()
    assert quiet.getvalue() == ""
    out = drawn.getvalue()
    assert "3/10" in out and "scene" in out and "3 grasps (33% +)" in out and "<" in out  # tqdm's count, elapsed<remaining


def test_progress_rates_count_from_the_first_ready_worker() -> None:
    p = Progress(scenes_total=4, scenes_done=0, now=0.0)
    p.started(now=30.0)  # 30 s of start-up and warm-up
    p.scene_finished(grasps=4, positives=2, now=32.0)
    s = p.state(in_flight=1, workers_ready=1, now=34.0)
    assert s.grasps_per_s == pytest.approx(1.0) and s.elapsed_s == pytest.approx(34.0)
    assert s.eta_s == pytest.approx(3 / 0.25)
