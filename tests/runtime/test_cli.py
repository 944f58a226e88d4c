"""CLI habits: a closed pipe ends a command quietly; no command writes a file that was not asked for."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.cli import main
from tests.policy.conftest import write_grasp_dataset
from tests.runtime.daemon.helpers import SMALL_ENCODER


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "ds"
    write_grasp_dataset(path, scenes=6, attempts_per_scene=3)
    return path


def test_a_closed_pipe_ends_the_command_quietly(dataset: Path) -> None:
    # `vtgrasp dataset info DIR --json | head -c 10`: head leaves after 10 bytes, the rest of the output meets a closed pipe
    r = subprocess.run(f"{sys.executable} -m runtime.cli dataset info {dataset} --json | head -c 10; echo; exit ${{PIPESTATUS[0]}}",
                       shell=True, executable="/bin/bash", capture_output=True, text=True, timeout=120)
    assert len(r.stdout.strip()) == 10 and r.stdout.startswith("{")
    assert "Traceback" not in r.stderr and "BrokenPipeError" not in r.stderr, r.stderr
    assert r.returncode in (0, 141)  # 141: the output was cut by the reader; 0: it fitted into the pipe before head left


def _model_with_history(path: Path) -> Path:
    import torch

    from perception.encoder import EncoderConfig
    from policy.training.export import build_metadata, export_onnx
    from policy.training.model import GraspCNN, ModelConfig

    enc = EncoderConfig.from_dict(SMALL_ENCODER)
    torch.manual_seed(0)
    model = GraspCNN(ModelConfig(in_channels=len(enc.channel_names), height_px=enc.output_height_px,
                                 width_px=enc.output_width_px, widths=(4, 8), hidden=8, dropout=0.0,
                                 channel_names=enc.channel_names))
    history = [{"step": s, "epoch": s / 10, "val_error_rate": e} for s, e in ((10, 0.45), (20, 0.4), (30, 0.38))]
    export_onnx(model.eval(), path, build_metadata(model, encoder_config=enc.to_dict(), training={"history": history}))
    return path


def test_evaluate_writes_its_plot_only_where_asked(dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    model = _model_with_history(tmp_path / "m.onnx")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    assert main(["evaluate", "--model", str(model), "--data", str(dataset)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["plot"] is None and out["n"] == 18 and list(cwd.iterdir()) == []  # nothing dropped in the working directory
    assert main(["evaluate", "--model", str(model), "--data", str(dataset), "--out", str(tmp_path / "eval")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["plot"] == str(tmp_path / "eval" / "error_vs_steps.svg") and Path(out["plot"]).read_text().startswith("<svg")
    assert main(["evaluate", "--model", str(model), "--data", str(dataset), "--plot", str(tmp_path / "p.svg")]) == 0
    assert json.loads(capsys.readouterr().out)["plot"] == str(tmp_path / "p.svg") and (tmp_path / "p.svg").is_file()
    assert list(cwd.iterdir()) == []


def test_training_progress_is_a_bar_on_a_terminal_and_lines_in_a_log() -> None:
    import io

    from runtime.commands._progress import EpochBar

    points = [{"epoch": e, "step": 10 * k, "train_loss": 0.6, "val_loss": 0.5, "val_error_rate": 0.3, "val_roc_auc": 0.8,
               **({"best": k == 2} if float(e).is_integer() else {})} for k, e in enumerate((0.5, 1.0, 2.0), start=1)]
    log, term = io.StringIO(), io.StringIO()
    for stream, enabled in ((log, None), (term, True)):  # a StringIO is no terminal: lines, as CI logs want
        bar = EpochBar("[run] ", total_epochs=4, stream=stream, enabled=enabled)
        for p in points:
            bar(p)
        bar.close()
    assert log.getvalue().splitlines()[0].startswith("[run] epoch   0.50 step     10") and "\r" not in log.getvalue()
    assert len(log.getvalue().splitlines()) == 3 and log.getvalue().splitlines()[1].endswith("*")  # the best point
    out = term.getvalue()
    assert "epoch 2.00/4" in out and "epoch/s" in out and "50%" in out and "val error 0.3000" in out
    assert out.count("[run] epoch") == 2  # one line kept per finished epoch, above the bar
