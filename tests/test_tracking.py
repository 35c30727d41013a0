"""Run tracking: TensorBoard scalars for each evaluation row; W&B only when asked, with a clear error."""

import sys

import pytest

from dmc.errors import DmcError
from dmc.experiments.tracking import Tracker


def test_tensorboard_scalars_are_written_per_evaluation(tmp_path):
    from tensorboard_reader import scalars

    t = Tracker(tmp_path, "run", {"algo": "dmc"})
    t.log({"step": 100, "normalized": 12.5, "return_mean": 400.0, "q_loss": 0.25, "note": "x",
           "source_normalized": 3.0, "target_action_mse": 0.01})
    t.log({"step": 200, "normalized": 20.0, "return_mean": 600.0, "q_loss": 0.125,
           "source_normalized": 4.0, "target_action_mse": 0.02})
    t.close()
    got = scalars(tmp_path / "tb")
    assert got["eval/normalized"] == [(100, 12.5), (200, 20.0)]
    assert got["train/q_loss"] == [(100, 0.25), (200, 0.125)]
    assert "train/note" not in got  # only numbers become scalars
    # the source-simulator return and the action distance to the data are evaluations too
    assert got["eval/source_normalized"] == [(100, 3.0), (200, 4.0)] and "eval/target_action_mse" in got


def test_wandb_without_the_package_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # makes `import wandb` raise ImportError
    with pytest.raises(DmcError, match=r"pip install 'dmc\[wandb\]'"):
        Tracker(tmp_path, "run", {}, wandb=True)


def test_a_full_disk_in_the_event_writer_names_the_runs_tb_folder(tmp_path, monkeypatch):
    from dmc.errors import os_error_line

    t = Tracker(tmp_path, "run", {})

    def full(*a, **kw):
        raise OSError(28, "No space left on device")  # what the writer raises: no file named

    monkeypatch.setattr(t.tb, "add_scalar", full)
    for call in (lambda: t.log({"step": 1, "normalized": 1.0}), lambda: t.log_losses([(1, {"q_loss": 0.5})])):
        with pytest.raises(OSError) as e:
            call()
        assert os_error_line(e.value) == f"{tmp_path / 'tb'}: No space left on device"
    monkeypatch.undo()
    t.close()


def test_a_full_disk_while_a_sweep_appends_its_results_names_the_file(tmp_path, monkeypatch):
    import os

    from dmc.errors import os_error_line
    from dmc.experiments.sweep import _append

    path = tmp_path / "results.jsonl"
    _append(path, {"run": "a"})

    def full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as e:
        _append(path, {"run": "b"})
    assert os_error_line(e.value) == f"{path}: No space left on device"
