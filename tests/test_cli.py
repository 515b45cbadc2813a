"""The ``torchgpvi`` command: each rejection is one line on stderr, exit status 2, before any
work and with nothing left behind; the dispatcher; the progress output."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchgpvi import cli
from torchgpvi.cli import common, train_pendulum

ROOT = Path(__file__).resolve().parents[1]


def _reject(capsys, tmp_path, argv, expected, command=("train", "pendulum")):
    logdir = tmp_path / "runs"
    rc = cli.main([*command, "--logdir", str(logdir), *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith(f"torchgpvi {' '.join(command)}: error: "), err
    assert "\n" not in err, err  # one line
    assert expected in err, err
    assert not logdir.exists()  # nothing was created
    return err


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--device", "gpu"], "--device gpu: not a torch device; use cpu, cuda or cuda:N"),
        (["--device", "mps"], "use --device cpu"),
        (["--episodes", "0"], "--episodes 0: must be >= 1"),
        (["--episodes", "-1"], "--episodes -1: must be >= 1"),
        (["--realtime", "0"], "--realtime 0.0: a control rate must be > 0 Hz"),
        (["--seed", "-3"], "--seed -3: must be >= 0"),
        (["--agent.gamma", "1.5"], "gamma: must lie in [0.0, 1.0)"),
        (["--agent.state-dim", "3"], "expected 3 values each"),
    ],
)
def test_train_pendulum_rejects_bad_values(capsys, tmp_path, argv, expected):
    _reject(capsys, tmp_path, argv, expected)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this build has CUDA and a device")
def test_cuda_is_rejected_when_this_build_cannot_use_it(capsys, tmp_path):
    err = _reject(capsys, tmp_path, ["--device", "cuda"], "--device cuda: ")
    assert "use --device cpu" in err
    _reject(capsys, tmp_path, ["--device", "cuda:1"], "--device cuda:1: ")


def test_output_paths_that_cannot_be_written_are_rejected(capsys, tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    _reject(capsys, tmp_path, ["--results", str(a_file / "r.json")], "is a file, not a folder")
    _reject(capsys, tmp_path, ["--checkpoint", str(tmp_path)], "is a folder; give a file path")
    err = _reject(capsys, tmp_path, ["--logdir", str(a_file / "sub")], "is a file, not a folder")
    assert "--logdir" in err
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        _reject(capsys, tmp_path, ["--results", str(ro / "r.json")], "cannot write in")
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "ro") == ["a_file"]


def test_every_subcommand_rejects_the_shared_options_alike(capsys, tmp_path):
    for command in (("train", "blimp"), ("reproduce", "pendulum"), ("bench",)):
        _reject(capsys, tmp_path, ["--device", "gpu"], "--device gpu: not a torch", command)
        _reject(capsys, tmp_path, ["--seed", "-1"], "--seed -1: must be >= 0", command)
    _reject(capsys, tmp_path, ["--repeats", "0"], "--repeats 0: must be >= 1", ("train", "blimp"))
    _reject(capsys, tmp_path, ["--steps", "0"], "--steps 0: must be >= 1", ("bench",))
    rp = ("reproduce", "pendulum")
    _reject(capsys, tmp_path, ["--ray-address", "auto"], "only with --backend ray", rp)


def test_a_failed_start_leaves_no_run_folder(capsys, tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise RuntimeError("no agent today")

    monkeypatch.setattr("torchgpvi.presets.pendulum_agent", boom)
    with pytest.raises(RuntimeError, match="no agent today"):
        train_pendulum.main(["--logdir", str(tmp_path / "runs"), "--episodes", "1"])
    assert list((tmp_path / "runs").iterdir()) == []


def test_run_folder_is_created_only_on_start_and_removed_on_failure(tmp_path):
    folder = common.RunFolder(tmp_path, "train", "Env-v0", 3)
    assert folder.path.name.startswith("train__Env-v0__3__") and not folder.path.exists()
    with pytest.raises(ValueError), folder.starting():
        (folder / "config.json").write_text("{}")
        raise ValueError
    assert not folder.path.exists()
    with folder.starting():
        pass
    assert folder.path.is_dir()
    assert common.RunFolder(tmp_path, "train", "Env-v0", 3).path != folder.path  # no clash


def test_config_overrides_round_trip():
    from torchgpvi.presets import PENDULUM

    changed = PENDULUM.replace(gamma=0.9, nu_dynamics=0.3, value_points=7)
    ov = common.config_overrides(changed, PENDULUM)
    assert ov == {"gamma": 0.9, "dynamics": {"nu": 0.3}, "value": {"preload": 7}}
    assert PENDULUM.replace(**ov) == changed
    assert common.config_overrides(PENDULUM, PENDULUM) == {}


def test_progress_prints_plain_lines_without_a_terminal():
    out = io.StringIO()
    p = common.Progress(4, "step", stream=out)
    assert p.bar is None and p.eta() == "?"
    p.update(2)
    p.status(eval_error=1.0)
    p.line("episode 1")
    p.close()
    assert out.getvalue() == "episode 1\n"


def test_dispatcher_lists_commands_and_rejects_unknown_ones(capsys):
    assert cli.main(["--help"]) == 0
    listing = capsys.readouterr().out
    for words in ("train pendulum", "train blimp", "reproduce pendulum", "bench"):
        assert f"torchgpvi {words}" in listing
    assert cli.main(["train", "rocket"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown command 'train rocket'" in err and "\n" not in err


def test_help_shows_defaults_choices_and_units():
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    out = subprocess.run(
        [sys.executable, "-m", "torchgpvi.cli", "train", "pendulum", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for piece in (
        "--seed",
        "--device",
        "--logdir",
        "(default: 10)",  # --episodes
        "{grid,gradient}",  # --agent.actions.selection
        "{posterior,none}",
        "N m",  # units
        "5 s",
        "--agent.dynamics.nu",
    ):
        assert piece in text, piece


def test_a_starved_real_time_episode_gets_one_warning_line():
    from types import SimpleNamespace

    from torchgpvi.cli.train_pendulum import STARVED, starved_warning

    def rec(sweeps):
        rt = None if sweeps is None else {"sweeps_per_step": sweeps}
        return SimpleNamespace(episode=4, realtime=rt)

    line = starved_warning(rec(0.3))
    assert line is not None and "\n" not in line
    assert "episode 4" in line and "0.30 sweeps per step" in line and "starved" in line
    assert starved_warning(rec(STARVED)) is None and starved_warning(rec(1.2)) is None
    assert starved_warning(rec(None)) is None  # not on the wall clock: nothing to starve


def test_the_real_time_cli_line_counts_dropped_transitions():
    from types import SimpleNamespace

    from torchgpvi.cli.train_pendulum import _realtime_text

    rt = dict.fromkeys(
        ("act_ms_p99", "observe_ms_p99", "adopt_ms_p99", "missed_deadlines", "sweeps_per_step"), 1
    )
    assert "dropped 7" in _realtime_text(SimpleNamespace(realtime=rt, dropped=7))


def test_bench_times_the_installed_agent_and_records_the_machine(capsys, tmp_path):
    argv = ["bench", "--warm-steps", "3", "--steps", "4", "--logdir", str(tmp_path)]
    assert cli.main([*argv, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "act + observe" in out and "greedy act" in out
    (path,) = tmp_path.glob("*/results.json")
    res = json.loads(path.read_text())
    assert res["args"]["steps"] == 4 and res["args"]["warm_steps"] == 3
    assert 0 < res["step_ms"] <= res["step_ms_p90"] and 0 < res["act_ms"] <= res["act_ms_p90"]
    assert 1 <= res["n_dynamics"] <= 7  # at most one point per observed transition
    assert res["machine"]["torch_threads"] == 1 and res["machine"]["device"] == "cpu"
    if (ROOT / ".git").exists():  # a source checkout records its commit
        assert len(res["machine"]["commit"]) >= 7


def test_what_closing_says_after_ctrl_c_is_folded_into_the_one_interrupted_line(capsys):
    """After Ctrl-C, transitions the learner process had not learned are discarded and said:
    in the command's one ``interrupted`` line, not as a warning before it."""
    import dataclasses
    import warnings

    from torchgpvi.cli.common import close_agent, run_command
    from torchgpvi.errors import TorchGPVIWarning

    class Agent:
        closed = 0

        def close(self):
            self.closed += 1
            warnings.warn(
                "close(): 2 observed transitions were not yet learned",
                TorchGPVIWarning,
                stacklevel=2,
            )

    agent = Agent()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing escapes as a warning
        with pytest.raises(KeyboardInterrupt, match="2 observed transitions"):
            close_agent(agent, interrupted=True)
    assert agent.closed == 1

    @dataclasses.dataclass
    class Args:
        pass

    def main(args):
        try:
            raise KeyboardInterrupt
        finally:
            close_agent(agent, interrupted=True)

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert run_command("torchgpvi x", Args, main, []) == 130
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err == [
        "torchgpvi x: interrupted; the results written so far are kept "
        "(close(): 2 observed transitions were not yet learned)"
    ]
    with warnings.catch_warnings(record=True) as caught:  # without Ctrl-C: a warning, as ever
        warnings.simplefilter("always")
        close_agent(agent, interrupted=False)
    assert agent.closed == 3 and [str(w.message) for w in caught] == [
        "close(): 2 observed transitions were not yet learned"
    ]
