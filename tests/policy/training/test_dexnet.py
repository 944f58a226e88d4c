"""The Dex-Net 2.0 loader and experiment, on small synthetic files written in the documented layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hal.errors import ConfigError
from policy.training.dexnet import (
    DexNetConfig,
    DexNetError,
    build_inputs,
    compare_depth_vs_touch,
    load_dexnet,
    simulate_contacts,
    summary_table,
    tactile_blobs,
)
from tests.policy.conftest import TINY_MODEL

TABLE_M = 0.70


def write_dexnet(directory: Path, *, files: int = 3, per_file: int = 100, seed: int = 0, object_labels: bool = False,
                 metric: str = "robust_ferrari_canny") -> dict[str, np.ndarray]:
    """Boxes on a table, centred near the grasp axis; the grasp succeeds (robust epsilon 0.004 > 0.002) when both jaws touch
    the box below its top (the jaw plane is lower than the top) and the box is narrow enough to fit between the jaws."""
    rng = np.random.default_rng(seed)
    directory.mkdir(parents=True, exist_ok=True)
    everything: dict[str, list[np.ndarray]] = {"depth": [], "pose": [], "metric": [], "obj": []}
    for f in range(files):
        n = per_file if (f < files - 1 or files == 1) else per_file - 15  # the last file is shorter, as in the real set
        depth = np.full((n, 32, 32, 1), TABLE_M, dtype=np.float32) + rng.normal(0, 1e-4, (n, 32, 32, 1)).astype(np.float32)
        pose = np.zeros((n, 7), dtype=np.float32)
        metric_v = np.zeros(n, dtype=np.float32)
        obj = np.zeros(n, dtype=np.int64)
        for i in range(n):
            half = int(rng.integers(2, 14))
            top = TABLE_M - float(rng.uniform(0.01, 0.06))
            c0 = 16 + int(rng.integers(-3, 4))
            r0, r1 = int(rng.integers(6, 14)), int(rng.integers(18, 26))
            depth[i, r0:r1, max(0, c0 - half) : c0 + half, 0] = top
            grasp_depth = top + float(rng.uniform(-0.015, 0.03))  # < top: jaws pass above the box
            pose[i] = [16, 16, grasp_depth, 0.0, 16, 16, 20]
            ok = grasp_depth > top and half <= 11
            metric_v[i] = 0.004 if ok else 0.0005
            obj[i] = f * 5 + i % 5
        np.savez_compressed(directory / f"depth_ims_tf_table_{f:05d}.npz", depth)
        np.savez_compressed(directory / f"hand_poses_{f:05d}.npz", pose)
        np.savez_compressed(directory / f"{metric}_{f:05d}.npz", metric_v)
        if object_labels:
            np.savez_compressed(directory / f"object_labels_{f:05d}.npz", obj)
        for k, v in (("depth", depth), ("pose", pose), ("metric", metric_v), ("obj", obj)):
            everything[k].append(v)
    return {k: np.concatenate(v) for k, v in everything.items()}


def test_loads_the_layout(tmp_path) -> None:
    truth = write_dexnet(tmp_path, files=3, per_file=40)
    data = load_dexnet(tmp_path)
    assert len(data) == 40 + 40 + 25
    assert data.depth_m.shape == (105, 32, 32) and data.depth_m.dtype == np.float32
    np.testing.assert_array_equal(data.grasp_depth_m, truth["pose"][:, 2])
    np.testing.assert_array_equal(data.labels, (truth["metric"] > 0.002).astype(int))
    assert data.group_source == "file" and set(data.groups) == {"file00000", "file00001", "file00002"}
    assert data.file_numbers == (0, 1, 2)
    s = data.summary()
    assert s["n"] == 105 and s["positives"] == int(data.labels.sum()) and s["group_source"] == "file"


def test_object_labels_limits_and_other_metrics(tmp_path) -> None:
    truth = write_dexnet(tmp_path, files=3, per_file=40, object_labels=True, metric="robust_wrench_resistance")
    with pytest.raises(DexNetError, match="missing"):
        load_dexnet(tmp_path)  # no robust_ferrari_canny files
    cfg = DexNetConfig(metric="robust_wrench_resistance", threshold=0.001, max_files=2)
    data = load_dexnet(tmp_path, cfg)
    assert len(data) == 80 and data.group_source == "object_labels"
    np.testing.assert_array_equal(data.groups, np.char.add("obj", truth["obj"][:80].astype(str)))
    assert len(load_dexnet(tmp_path, DexNetConfig(metric="robust_wrench_resistance", max_datapoints=55))) == 55


def test_bad_folders(tmp_path) -> None:
    with pytest.raises(DexNetError, match="not found"):
        load_dexnet(tmp_path / "nope")
    with pytest.raises(DexNetError, match="no depth_ims_tf_table"):
        load_dexnet(tmp_path)
    write_dexnet(tmp_path, files=1, per_file=20)
    np.savez(tmp_path / "hand_poses_00000.npz", np.zeros((19, 7), np.float32))
    with pytest.raises(DexNetError, match="hand poses"):
        load_dexnet(tmp_path)
    # an object array would need pickle: refused, not executed
    np.savez(tmp_path / "hand_poses_00000.npz", np.array([{"a": 1}] * 20, dtype=object))
    with pytest.raises(DexNetError, match="cannot read"):
        load_dexnet(tmp_path)
    with pytest.raises(ConfigError):
        DexNetConfig(depth_mode="inverse")


def test_contacts_from_the_depth_profile_along_the_axis() -> None:
    depth = np.full((3, 32, 32), TABLE_M, dtype=np.float32)
    depth[:, 10:22, 9:21] = 0.65  # a box from column 9 to 20 on the middle row
    grasp = np.array([0.66, 0.64, 0.66], dtype=np.float32)  # jaw plane below the top, above it, below it
    c = simulate_contacts(depth, grasp)
    assert c[0].tolist() == [9, 20]
    assert c[1].tolist() == [-1, -1]  # the jaws close above the box: no touch
    narrow = simulate_contacts(depth[2:], grasp[2:], DexNetConfig(jaw_open_px=5))
    assert narrow[0].tolist() == [11, 20]  # the left jaw opens to column 11 and is already on the box
    off_axis = depth[:1].copy()
    off_axis[:, 16, :] = TABLE_M  # the box does not cross the middle row
    assert simulate_contacts(off_axis, grasp[:1])[0].tolist() == [-1, -1]


def test_constant_peak_blobs() -> None:
    maps = tactile_blobs(np.array([[5, 26], [-1, -1], [15, 16]]), (32, 32))
    assert maps.shape == (3, 32, 32)
    assert maps[0, 16, 5] == pytest.approx(1.0) and maps[0, 16, 26] == pytest.approx(1.0)
    # radius 1 + a Gaussian truncated at 4 sigma: a blob reaches 5 pixels from its contact, no further
    assert maps[0].max() == pytest.approx(1.0) and maps[0, 16, 10] > 0 and maps[0, 16, 11:21].max() == 0.0
    assert not maps[1].any()
    assert maps[2].max() == pytest.approx(1.0)  # overlapping blobs never exceed the constant peak
    cfg = DexNetConfig(constant_peak=2.5, blob_radius_px=2, blob_sigma_px=0.0)
    wide = tactile_blobs(np.array([[9, -1]]), (32, 32), cfg)
    assert wide[0, 14:19, 7:12].min() == pytest.approx(2.5) and wide.sum() == pytest.approx(2.5 * 25)


def test_inputs(tmp_path) -> None:
    write_dexnet(tmp_path, files=1, per_file=30)
    data = load_dexnet(tmp_path)
    X, names = build_inputs(data, touch=True)
    assert X.shape == (30, 2, 32, 32) and names == ("depth", "tactile_constant")
    # relative depth: the jaw plane is 0
    np.testing.assert_allclose(X[:, 0, 0, 0], data.depth_m[:, 0, 0] - data.grasp_depth_m, atol=1e-6)
    X1, names1 = build_inputs(data, touch=False)
    assert X1.shape == (30, 1, 32, 32) and names1 == ("depth",)


@pytest.mark.slow
def test_depth_vs_touch_comparison_end_to_end(tmp_path) -> None:
    from policy.training.train import TrainConfig

    write_dexnet(tmp_path / "dn", files=3, per_file=120, object_labels=True)
    data = load_dexnet(tmp_path / "dn")
    seen: list[str] = []
    res = compare_depth_vs_touch(
        data, train_config=TrainConfig(max_epochs=4, seed=0, learning_rate=3e-3, evals_per_epoch=2, model=TINY_MODEL),
        out_dir=tmp_path / "out", progress=lambda name, point: seen.append(name),
    )
    assert set(seen) == {"depth", "depth+touch"}
    for name in ("depth", "depth+touch"):
        test = res[name]["test"]
        majority = max(test["positives"], test["n"] - test["positives"]) / test["n"]
        assert test["error_rate"] < 1 - majority  # each learned something beyond the majority class
        assert len(res[name]["history"]) >= 4
    assert res["error_ratio"] == pytest.approx(res["depth+touch"]["test"]["error_rate"] / res["depth"]["test"]["error_rate"])
    svg = Path(res["plot"]).read_text()
    assert svg.count("<polyline") == 2
    assert (tmp_path / "out" / "depth_touch" / "checkpoint.json").is_file()
    json.dumps(res)  # the results are JSON-ready
    table = summary_table(res)
    assert "| depth+touch |" in table and "error ratio" in table
