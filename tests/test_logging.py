"""Tests of torchgpvi.logging: back-ends, averaging, and reading event files back."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchgpvi.errors import InputValidationError
from torchgpvi.logging import (
    Logger,
    MemoryLogger,
    MultiLogger,
    NullLogger,
    TensorBoardLogger,
    list_tags,
    read_hparams,
    read_scalars,
)

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _image(h: int = 6, w: int = 8) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)


@dataclasses.dataclass(frozen=True)
class _Config:
    lr: float = 0.01
    episodes: int = 5
    env: str = "Pendulum"
    double: bool = True


def test_tensorboard_roundtrip(tmp_path: Path) -> None:
    with TensorBoardLogger(tmp_path) as logger:
        logger.record("charts/eval_error", 1.0)
        logger.record("charts/eval_error", torch.tensor(3.0))  # averaged with the above
        logger.record("losses/mll", torch.tensor([-2.5], dtype=torch.float64))
        logger.record("time/step_ms", np.float32(12.5))
        logger.record_image("charts/value", _image())
        logger.record_text("notes/run", "first *dump*")
        logger.dump(0)
        logger.record("charts/eval_error", 4)
        logger.record("losses/mll", -1.0)
        logger.dump(10)
        logger.record_hparams(_Config(), {"charts/final_error": torch.tensor(0.5)})
        logger.dump(11)
    scalars = read_scalars(tmp_path)
    assert scalars["charts/eval_error"] == [(0, 2.0), (10, 4.0)]
    assert scalars["losses/mll"] == [(0, -2.5), (10, -1.0)]
    assert scalars["time/step_ms"] == [(0, 12.5)]
    assert scalars["charts/final_error"] == [(11, 0.5)]
    tags = list_tags(tmp_path)
    assert tags["images"] == ["charts/value"]
    assert "notes/run/text_summary" in tags["tensors"]
    assert "hyperparameters/text_summary" in tags["tensors"]
    assert set(tags["scalars"]) == {
        "charts/eval_error",
        "losses/mll",
        "time/step_ms",
        "charts/final_error",
    }
    assert read_hparams(tmp_path) == {
        "lr": 0.01,
        "episodes": 5.0,
        "env": "Pendulum",
        "double": True,
    }


def test_tensorboard_image_size(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    with TensorBoardLogger(tmp_path) as logger:
        logger.record_image("img/a", _image(5, 7))
        logger.record_image("img/rgba", np.zeros((3, 4, 4), dtype=np.uint8))
        logger.dump(2)
    acc = EventAccumulator(str(tmp_path), size_guidance={"images": 0})
    acc.Reload()
    (ev,) = acc.Images("img/a")
    assert (ev.step, ev.height, ev.width) == (2, 5, 7)
    assert acc.Images("img/rgba")[0].width == 4


def test_flush_on_dump_without_close(tmp_path: Path) -> None:
    logger = TensorBoardLogger(tmp_path, flush_secs=3600)
    logger.record("a/b", 1.0)
    logger.dump(1)
    assert read_scalars(tmp_path) == {"a/b": [(1, 1.0)]}
    logger.close()
    logger.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        logger.record("a/b", 1.0)


def test_hparams_nested_and_odd_values(tmp_path: Path) -> None:
    with TensorBoardLogger(tmp_path) as logger:
        logger.record_hparams(
            {
                "gp": {"lr": np.float64(0.1), "iters": np.int64(3)},
                "shape": (2, 3),
                "none": None,
                "t": torch.tensor(2.0),
            }
        )
    assert read_hparams(tmp_path) == {
        "gp.lr": 0.1,
        "gp.iters": 3.0,
        "shape": "(2, 3)",
        "none": "None",
        "t": 2.0,
    }
    assert read_scalars(tmp_path) == {}


def test_read_back_of_empty_run(tmp_path: Path) -> None:
    assert read_scalars(tmp_path) == {}
    assert read_hparams(tmp_path) == {}
    assert list_tags(tmp_path) == {"scalars": [], "images": [], "tensors": []}
    with pytest.raises(InputValidationError, match="^logdir"):
        read_scalars(tmp_path / "missing")


def test_memory_logger() -> None:
    logger = MemoryLogger()
    logger.record("losses/mll", torch.tensor(1.0, requires_grad=True) * 2)
    logger.record("losses/mll", 4.0)
    logger.record_image("img", _image())
    logger.record_text("txt", "hi")
    logger.dump(3)
    logger.dump(4)  # nothing pending: only the step is noted
    logger.record_hparams({"a": 1, "b": {"c": "x"}}, {"m": torch.tensor(2.0)})
    assert logger.scalars == {"losses/mll": [(3, 3.0)]}
    assert logger.last("losses/mll") == 3.0
    assert logger.steps == [3, 4]
    assert logger.images["img"][0][0] == 3
    np.testing.assert_array_equal(logger.images["img"][0][1], _image())
    assert logger.texts == {"txt": [(3, "hi")]}
    assert logger.hparams == [({"a": 1, "b.c": "x"}, {"m": 2.0})]
    logger.dump(5)
    assert logger.scalars["m"] == [(5, 2.0)]


def test_tensor_values_are_snapshotted() -> None:
    logger = MemoryLogger()
    t = torch.tensor(1.0)
    logger.record("x", t)
    t += 10.0  # mutated after recording
    logger.dump(0)
    assert logger.last("x") == 1.0


def test_multi_logger(tmp_path: Path) -> None:
    mem = MemoryLogger()
    with MultiLogger(TensorBoardLogger(tmp_path), mem, NullLogger()) as logger:
        logger.record("charts/x", 1.0)
        logger.record_image("img", _image())
        logger.record_text("t", "x")
        logger.record_hparams({"lr": 0.5})
        logger.dump(7)
    assert mem.scalars == {"charts/x": [(7, 1.0)]}
    assert read_scalars(tmp_path) == {"charts/x": [(7, 1.0)]}
    assert read_hparams(tmp_path) == {"lr": 0.5}
    with pytest.raises(RuntimeError):
        mem.dump(8)
    with pytest.raises(InputValidationError, match="^loggers"):
        MultiLogger(mem, object())  # type: ignore[arg-type]


def test_null_logger_is_a_noop() -> None:
    logger = NullLogger()
    assert isinstance(logger, Logger)
    with logger as lg:
        lg.record("anything", object())  # type: ignore[arg-type]
        lg.record_image("img", None)
        lg.record_text("t", "x")
        lg.record_hparams({"a": 1}, {"m": 1.0})
        lg.dump(-1)
    logger.close()
    assert vars(logger) == {}


def test_matplotlib_figure() -> None:
    mpl = pytest.importorskip("matplotlib")
    mpl.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 1), dpi=50)
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1])
    logger = MemoryLogger()
    logger.record_image("charts/fig", fig)
    logger.dump(0)
    (_, im) = logger.images["charts/fig"][0]
    assert im.shape == (50, 100, 3) and im.dtype == np.uint8
    assert im.min() < 255  # something was drawn


def test_matplotlib_not_needed_for_arrays(monkeypatch: pytest.MonkeyPatch) -> None:
    # Make ``import matplotlib`` fail, as when the optional extra is not installed.
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    logger = MemoryLogger()
    logger.record_image("img", _image())
    logger.dump(0)
    assert logger.images["img"][0][0] == 0
    with pytest.raises(InputValidationError, match="^image: .*matplotlib"):
        logger.record_image("img", object())


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda lg: lg.record("", 1.0), "key"),
        (lambda lg: lg.record(3, 1.0), "key"),
        (lambda lg: lg.record("a", "1.0"), "value"),
        (lambda lg: lg.record("a", True), "value"),
        (lambda lg: lg.record("a", torch.ones(2)), "value"),
        (lambda lg: lg.record("a", torch.tensor(1 + 1j)), "value"),
        (lambda lg: lg.record("a", None), "value"),
        (lambda lg: lg.record_image("a", np.zeros((4, 4), dtype=np.uint8)), "image"),
        (lambda lg: lg.record_image("a", np.zeros((4, 4, 3))), "image"),
        (lambda lg: lg.record_image("a", np.zeros((0, 4, 3), dtype=np.uint8)), "image"),
        (lambda lg: lg.record_image("a", [[1, 2]]), "image"),
        (lambda lg: lg.record_text("a", 3), "text"),
        (lambda lg: lg.record_hparams([1, 2]), "hparams"),
        (lambda lg: lg.record_hparams({1: 2}), "hparams"),
        (lambda lg: lg.record_hparams({"a": 1}, {"m": "x"}), "metrics"),
        (lambda lg: lg.record_hparams({"a": 1}, [1]), "metrics"),
        (lambda lg: lg.dump(-1), "step"),
        (lambda lg: lg.dump(1.5), "step"),
    ],
)
def test_bad_arguments(call, name: str) -> None:  # noqa: ANN001
    with pytest.raises(InputValidationError, match=f"^{name}"):
        call(MemoryLogger())


def test_bad_logdir() -> None:
    with pytest.raises(InputValidationError, match="^logdir"):
        TensorBoardLogger("")
    with pytest.raises(InputValidationError, match="^flush_secs"):
        TensorBoardLogger("unused", flush_secs=0)
