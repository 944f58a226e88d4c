import json

import cv2
import numpy as np
import pytest

from perception.errors import PerceptionInputError
from perception.viz import depth_to_bgr, heat_overlay, overlay_all, tactile_figure
from runtime.cli import main


def test_heat_overlay_colours_only_the_blobs():
    base = np.full((40, 60, 3), 100, np.uint8)
    ch = np.zeros((40, 60), np.float32)
    np.testing.assert_array_equal(heat_overlay(base, ch), base)
    ch[10:15, 10:15] = 0.3
    ch[25:30, 40:45] = -0.6
    out = heat_overlay(base, ch)
    np.testing.assert_array_equal(out[0, 0], base[0, 0])  # transparent where the channel is 0
    r_pos, r_neg = out[12, 12].astype(int), out[27, 42].astype(int)
    assert r_pos[2] > r_pos[0]  # positive: red (BGR)
    assert r_neg[0] > r_neg[2]  # negative: blue
    assert np.abs(r_neg - 100).sum() > np.abs(r_pos - 100).sum()  # larger magnitude, more opaque
    with pytest.raises(PerceptionInputError):
        heat_overlay(base, ch[:10])


def test_figure_has_a_tile_per_channel_and_the_overlay():
    base = depth_to_bgr(np.full((48, 64), 0.5, np.float32))
    ch = np.zeros((3, 48, 64), np.float32)
    ch[:, 20:25, 20:25] = [[[0.1]], [[-0.2]], [[0.05]]]
    fig = tactile_figure(base, ch, ["x", "y", "z"], tile_width=64)
    assert fig.shape == (48, 64 * 5, 3)
    assert overlay_all(base, ch)[22, 22].tolist() != base[22, 22].tolist()


def test_cli_demo_writes_a_png(tmp_path, capsys):
    out = tmp_path / "fig.png"
    assert main(["viz", "--demo", "--out", str(out), "--candidates", "5"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 1000
    assert info["channels"] == ["depth", "tactile_normal_x", "tactile_normal_y", "tactile_normal_z"]
    assert info["contacts_used"] >= 2 and info["png"] == str(out)


def test_cli_npz_input_and_missing_keys(tmp_path, capsys, table_frame):
    f = table_frame
    npz = tmp_path / "grasp.npz"
    P = np.array([[0.1, 0.05, 0.52], [0.0, 0.0, 0.49]])
    np.savez(npz, depth_m=f.depth_m, K=f.intrinsics.K, taxel_positions_cam=P, taxel_normals_cam=np.tile([0, 0, -1.0], (2, 1)),
             contact=np.array([True, True]))
    out = tmp_path / "npz.png"
    assert main(["viz", "--input", str(npz), "--out", str(out), "--representation", "thickness", "--on", "depth"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["channels"] == ["depth", "tactile_thickness"] and info["contacts_used"] == 2
    assert cv2.imread(str(out)) is not None
    bad = tmp_path / "bad.npz"
    np.savez(bad, depth_m=f.depth_m)
    assert main(["viz", "--input", str(bad), "--out", str(tmp_path / "x.png")]) == 2
    assert "lacks" in capsys.readouterr().err
