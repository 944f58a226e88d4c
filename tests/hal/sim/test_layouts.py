"""Taxel layouts in SAPIEN: every shipped layout builds a hand, and any layout can be read on a hand built from another."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from hal.layout import layout_files, load_layout, taxel_frames
from hal.registry import create
from hal.sim.config import SimWorldConfig
from hal.sim.oracle import Oracle
from hal.sim.trial import run_scripted_trial
from hal.sim.world import SimWorld

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("name", [p.name for p in layout_files()])
def test_every_layout_builds_a_hand_whose_taxel_frames_are_its_urdfs(name: str) -> None:
    layout = load_layout(name)
    world = SimWorld(SimWorldConfig(render=False), layout=layout)
    try:
        world.reset(0)
        assert world.hand is not None
        links, T = taxel_frames(layout)
        assert world.hand.taxel_link == links
        np.testing.assert_allclose(world.hand.T_link_taxel, T, atol=2e-6)  # the URDF keeps 6 significant digits
    finally:
        world.close()


def _scripted_trial_on(hand_layout: str, array_layout: str | None, seed: int) -> Any:
    """The scripted trial on a hand built from ``hand_layout``'s URDF, read by an array of ``array_layout`` (None: the
    hand's own)."""
    world = SimWorld(SimWorldConfig(render=False), layout=load_layout(hand_layout))
    world.reset(0)
    tactile_cfg = {"type": "sim"} if array_layout is None else {"type": "sim", "layout": array_layout}
    devices = {c: create(c, tactile_cfg if c == "tactile" else {"type": "sim"}, world=world) for c in ("gripper", "arm", "tactile")}
    for d in devices.values():
        d.connect()
    try:
        if array_layout is not None:
            assert world.layout.layout_id != devices["tactile"].layout.layout_id
        rig = SimpleNamespace(world=world, camera=None, oracle=Oracle(world), **devices)  # what run_scripted_trial reads
        return run_scripted_trial(rig, seed, render=False)  # type: ignore[arg-type]
    finally:
        for d in devices.values():
            d.close()
        world.close()


def test_a_layout_read_on_another_layouts_hand_reads_what_its_own_hand_reads() -> None:
    # taxel frames are massless and stripped from the articulation: the physics is the same, so the wide layout's array on
    # a hand built from the 2x3 layout's URDF must see exactly what it sees on a hand built from its own URDF
    seed = 3
    a = _scripted_trial_on("takktile_3f_default.json", "takktile_3f_wide.json", seed)
    b = _scripted_trial_on("takktile_3f_wide.json", None, seed)
    assert a.valid and b.valid and a.success == b.success
    assert a.taxels_in_contact > 0
    assert a.taxels == b.taxels  # the same cells, by name
