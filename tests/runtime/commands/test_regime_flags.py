"""`--regime` on the commands that build simulated worlds: collect, sim grasp|render, daemon --sim (hal.sim.regime)."""

from __future__ import annotations

import argparse
import json

import pytest

from hal.errors import ConfigError
from runtime.cli import main
from runtime.collect.config import CollectConfig


def test_collect_config_carries_the_regime_and_old_configs_read_as_nominal() -> None:
    old = {"scenes": 3, "seed": 1}  # a collect.json from before regimes existed
    assert CollectConfig.from_dict(old).regime == "nominal"
    real = CollectConfig.from_dict({**old, "regime": "realistic"})
    assert real.to_dict()["regime"] == "realistic"
    assert real.differences(CollectConfig.from_dict(old)) == {"regime": ("realistic", "nominal")}  # resume refuses the mix
    with pytest.raises(ConfigError, match="regime"):
        CollectConfig(scenes=1, regime="harsh")


def test_daemon_sim_takes_the_regime_and_a_config_file_is_told_where_to_put_it() -> None:
    from runtime.commands.daemon import build_config

    base = dict(config=None, bind="127.0.0.1:0", token=None, model=None, log_dir=None, seed=None)
    cfg = build_config(argparse.Namespace(sim=True, regime="realistic", **base))
    wc = cfg.sim.world_config()
    assert wc.regime == "realistic" and wc.split == "test"  # the sim mode's held-out scenes are kept
    assert build_config(argparse.Namespace(sim=True, regime=None, **base)).sim.world_config().regime == "nominal"
    with pytest.raises(ConfigError, match="only applies to --sim") as exc:
        build_config(argparse.Namespace(sim=False, regime="realistic", **{**base, "config": "robot.yaml"}))
    assert "sim.world.regime" in str(exc.value.hint)


@pytest.mark.sim
def test_sim_grasp_runs_under_the_realistic_regime(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "grasp", "--seed", "5", "--no-render", "--regime", "realistic"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["regime"] == "realistic" and doc["valid"] is True and isinstance(doc["success"], bool)
    physical = doc["object"]["physical"]  # the drawn mass, centre of mass and friction of the grasped object
    assert 0.03 <= physical["mass_kg"] <= 1.13 and len(physical["com_offset_m"]) == 3
    with pytest.raises(SystemExit) as exc:  # argparse: not a regime, the usage line lists the regimes
        main(["sim", "grasp", "--seed", "5", "--no-render", "--regime", "harsh"])
    assert exc.value.code == 2 and "nominal" in capsys.readouterr().err
