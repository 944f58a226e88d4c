"""Secrets of the daemon (issue 19, defects 2, 12, 13): the token file is read and checked before anything starts (a bad
one exits 2 at once, it used to hang), a file every user can read is refused, tokens are visible ASCII, and the token
can come from --token-file or $VTGRASP_TOKEN instead of --token (which every user sees in `ps`)."""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hal.errors import ConfigError
from runtime.cli import build_parser
from runtime.cli import main as cli_main
from runtime.daemon.config import ApiConfig, read_token_file

REPO = Path(__file__).resolve().parents[3]


def _token_file(tmp_path: Path, text: str, mode: int = 0o600) -> Path:
    p = tmp_path / "token"
    p.write_text(text, encoding="utf-8")
    p.chmod(mode)
    return p


def test_the_token_file_mode_is_checked(tmp_path: Path) -> None:
    p = _token_file(tmp_path, "a-good-token-123\n", 0o644)
    with pytest.raises(ConfigError) as info:
        read_token_file(str(p))
    assert info.value.field == "api.token_file" and "every user" in str(info.value) and "chmod 600" in str(info.value)
    for mode in (0o666, 0o604, 0o601):
        p.chmod(mode)
        with pytest.raises(ConfigError, match="every user"):
            ApiConfig(token_file=str(p)).resolved_token()
    for mode in (0o600, 0o640, 0o400):  # owner only, or the daemon's group (root:vtgrasp 640)
        p.chmod(mode)
        assert ApiConfig(token_file=str(p)).resolved_token() == "a-good-token-123"


@pytest.mark.parametrize("text,words", [("short\n", "at least 8"), ("pässwörd-1234", "visible ASCII"),
                                        ("two words here", "visible ASCII"), ("tab\tinside-token", "visible ASCII"),
                                        ("", "at least 8")])
def test_tokens_are_visible_ascii_of_at_least_8_characters(tmp_path: Path, text: str, words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        read_token_file(str(_token_file(tmp_path, text)))
    if text.strip():
        with pytest.raises(ConfigError, match=words):
            ApiConfig(token=text.strip())


def test_a_missing_or_unreadable_token_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        read_token_file(str(tmp_path / "nope"))
    with pytest.raises(ConfigError, match="not a regular file"):
        read_token_file(str(tmp_path))
    (tmp_path / "bin").write_bytes(b"\xff\xfe-not-utf8-token")
    (tmp_path / "bin").chmod(0o600)
    with pytest.raises(ConfigError, match="cannot read"):
        read_token_file(str(tmp_path / "bin"))


def _args(**kw: object) -> argparse.Namespace:
    base = dict(sim=True, config=None, bind="127.0.0.1:0", token=None, token_file=None, model=None, log_dir=None, seed=None,
                regime=None, objects_dir=None)
    return argparse.Namespace(**{**base, **kw})


def test_token_file_and_environment_instead_of_the_visible_flag(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from runtime.commands.daemon import build_config

    monkeypatch.delenv("VTGRASP_TOKEN", raising=False)
    p = _token_file(tmp_path, "from-the-file-123")
    cfg = build_config(_args(bind="0.0.0.0:0", token_file=str(p)))  # off loopback: the file's token is enough
    assert cfg.api.token is None and cfg.api.resolved_token() == "from-the-file-123"
    monkeypatch.setenv("VTGRASP_TOKEN", "from-the-env-1234")
    assert build_config(_args(bind="0.0.0.0:0")).api.resolved_token() == "from-the-env-1234"
    assert build_config(_args(token_file=str(p))).api.resolved_token() == "from-the-file-123"  # the flag wins
    assert build_config(_args(token="from-the-flag-123")).api.resolved_token() == "from-the-flag-123"


def test_the_token_flag_stays_documented_as_visible(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["daemon", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--token TOKEN" in text and "VISIBLE to every user in `ps`" in text and "--token-file" in text


def test_a_bad_token_file_exits_2_before_anything_starts(tmp_path: Path, daemon_models: dict[str, Path],
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    short = _token_file(tmp_path, "short")
    code = cli_main(["daemon", "--sim", "--model", str(daemon_models["plain"]), "--log-dir", str(tmp_path / "log"),
                     "--bind", "127.0.0.1:0", "--token-file", str(short)])
    assert code == 2 and "api.token_file" in capsys.readouterr().err
    assert multiprocessing.active_children() == []  # no worker process was started
    assert not (tmp_path / "log").exists()  # nor the attempt log opened


def test_the_daemon_process_exits_2_on_a_missing_token_file(tmp_path: Path, daemon_models: dict[str, Path]) -> None:
    env = {k: v for k, v in os.environ.items() if k != "VTGRASP_TOKEN"}
    r = subprocess.run([sys.executable, "-m", "runtime.cli", "daemon", "--sim", "--model", str(daemon_models["plain"]),
                        "--log-dir", str(tmp_path / "log"), "--bind", "127.0.0.1:0", "--token-file", str(tmp_path / "no")],
                       cwd=REPO, capture_output=True, text=True, timeout=120, env=env)  # it used to hang for ever
    assert r.returncode == 2 and "api.token_file" in r.stderr and "cannot read" in r.stderr
