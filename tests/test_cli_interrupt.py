"""Ctrl-C in every CLI command: one line on stderr, exit status 130 within 2 s, the results
written so far kept, no process left behind (the learner process of a real-time run included).

Ctrl-C at a terminal signals the whole foreground process group; so does each test (the
command runs in its own session, and SIGINT goes to its group)."""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="process groups and /proc")

EXE = shutil.which("torchgpvi", path=os.path.dirname(sys.executable)) or "torchgpvi"


def _group(pgid: int) -> list[int]:
    """Live (non-zombie) processes of process group ``pgid``."""
    out = []
    for stat in glob.glob("/proc/[0-9]*/stat"):
        try:
            with open(stat) as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            out.append(int(stat.split("/")[2]))
    return out


def _interrupt(argv: list[str], ready, cwd: Path, timeout: float = 240.0) -> tuple[float, int, str]:
    """Run ``torchgpvi argv``, wait until ``ready()``, Ctrl-C it; (seconds to exit, status,
    stderr after the signal)."""
    err_path = cwd / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(
            [EXE, *argv],
            cwd=cwd,
            stdout=subprocess.DEVNULL,
            stderr=err,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    try:
        t_end = time.monotonic() + timeout
        while not ready():
            assert proc.poll() is None, err_path.read_text()
            assert time.monotonic() < t_end, "the command never got going"
            time.sleep(0.1)
        before = len(err_path.read_text())
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(10)
        took = time.monotonic() - t0
        deadline = time.monotonic() + 5
        while _group(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _group(proc.pid), "a process of the command outlived it"
        return took, rc, err_path.read_text()[before:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def _one_line(text: str) -> None:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1, text
    assert "interrupted" in lines[0] and "Traceback" not in text


def _results(root: Path) -> list[Path]:
    return sorted(root.glob("runs/*/results.json"))


@pytest.mark.parametrize("mode", [["--realtime", "40"], ["--deterministic"]])
def test_ctrl_c_in_train_pendulum_is_one_line_and_keeps_the_results(tmp_path, mode):
    argv = ["train", "pendulum", *mode, "--episodes", "40", "--no-progress"]
    took, rc, err = _interrupt(argv, lambda: bool(_results(tmp_path)), tmp_path)
    assert rc == 130 and took < 2.0, (rc, took, err)
    _one_line(err)
    episodes = json.loads(_results(tmp_path)[0].read_text())
    assert len(episodes["episodes"] if isinstance(episodes, dict) else episodes) >= 1
    assert list(tmp_path.glob("runs/*/agent.pt"))


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "blimp", "--no-progress"],
        ["reproduce", "pendulum", "--episodes", "2", "--jobs", "2", "--no-progress"],
        ["bench", "--steps", "100000", "--no-progress"],
    ],
    ids=["train-blimp", "reproduce-pendulum", "bench"],
)
def test_ctrl_c_in_every_other_command_is_one_line(tmp_path, argv):
    started = time.monotonic()
    took, rc, err = _interrupt(argv, lambda: time.monotonic() - started > 6.0, tmp_path)
    assert rc == 130 and took < 2.0, (rc, took, err)
    _one_line(err)
