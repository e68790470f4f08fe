"""Checkpoints run no code: crafted files are refused by every loader, old ones convert."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import forked
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_coach.runs.checkpoint import (
    FORMAT,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from torchrl_coach.runs.experiment import (
    build_run,
    load_policy,
    restore_run_state,
    save_models,
    save_run_state,
)
from torchrl_coach.runs.many_seeds import build_vectorized_run, restore_vectorized_state

ROOT = Path(__file__).resolve().parents[1]


def config(*overrides: str):
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        return compose("train", overrides=list(overrides))


class Payload:
    """What an attacker pickles: unpickling calls ``os.system`` (it creates ``marker``)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def craft(path: Path, meta: dict, marker: Path) -> Path:
    """A file that looks like a checkpoint of the right run, with the payload inside."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "meta": meta, "payload": {"updater": Payload(marker)}}, path)
    return path


def assert_armed(path: Path, marker: Path) -> None:
    """The crafted file does run its command under a full unpickler (the test is meaningful)."""
    torch.load(path, weights_only=False)
    assert marker.exists()
    marker.unlink()


def assert_refused(err: pytest.ExceptionInfo, path: Path, marker: Path) -> None:
    message = str(err.value)
    assert f"refusing to load {path}" in message and "posix.system" in message, message
    assert "could run code" in message
    assert not marker.exists()


def test_crafted_models_are_refused(tmp_path):
    run = build_run(config("method=d_coach"))
    marker = tmp_path / "ran"
    path = craft(tmp_path / "run" / "models.pt", run.meta, marker)
    assert_armed(path, marker)
    with pytest.raises(CheckpointError) as err:
        load_policy(tmp_path / "run")
    assert_refused(err, path, marker)
    # evaluate.py on that folder: one error line, no traceback, nothing run
    (tmp_path / "run" / "config.yaml").write_text("seed: 0\n")
    proc = forked.run(
        [sys.executable, str(ROOT / "recipes" / "evaluate.py"), str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode != 0 and not marker.exists()
    assert proc.stderr.startswith("error: refusing to load") and "Traceback" not in proc.stderr


def test_crafted_run_checkpoint_is_refused(tmp_path):
    run = build_run(config("method=d_coach"))
    marker = tmp_path / "ran"
    path = craft(tmp_path / "checkpoint.pt", run.meta, marker)
    assert_armed(path, marker)
    with pytest.raises(CheckpointError) as err:
        restore_run_state(run, tmp_path)
    assert_refused(err, path, marker)
    # what the library writes itself loads without a full unpickler
    save_run_state(run, tmp_path, {"step": 0, "episode": 0})
    save_models(run, tmp_path)
    assert restore_run_state(run, tmp_path) == {"step": 0, "episode": 0}
    torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    load_policy(tmp_path)


def test_crafted_many_seed_checkpoint_is_refused(tmp_path):
    run = build_vectorized_run(config("method=d_coach", "num_seeds=2"))  # envs not started
    marker = tmp_path / "ran"
    path = craft(tmp_path / "checkpoint.pt", {**run.meta, "num_seeds": 2}, marker)
    assert_armed(path, marker)
    with pytest.raises(CheckpointError) as err:
        restore_vectorized_state(run, tmp_path)
    assert_refused(err, path, marker)


def test_a_file_with_other_objects_is_refused_then_converted(tmp_path):
    # A checkpoint saved before its values were kept plain (here numpy values, as a loop
    # of one's own may have saved): refused with the command that converts it.
    path = tmp_path / "checkpoint.pt"
    meta = {"task": "plate-slide", "action_dim": np.int64(4)}
    payload = {"counters": {"step": np.int64(30)}, "returns": np.arange(3.0)}
    torch.save({"format": FORMAT, "meta": meta, "payload": payload}, path)
    with pytest.raises(CheckpointError, match="python -m torchrl_coach.runs.checkpoint convert"):
        load_checkpoint(path)
    proc = forked.run(
        [sys.executable, "-m", "torchrl_coach.runs.checkpoint", "convert", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    payload, meta = load_checkpoint(path)
    assert payload["counters"]["step"] == 30 and meta["action_dim"] == 4
    assert torch.equal(payload["returns"], torch.arange(3.0, dtype=torch.float64))
    # a file that is no checkpoint of this library is not converted
    torch.save({"something": 1}, tmp_path / "other.pt")
    proc = forked.run(
        [
            sys.executable,
            "-m",
            "torchrl_coach.runs.checkpoint",
            "convert",
            str(tmp_path / "other.pt"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0 and "not a torchrl_coach checkpoint" in proc.stderr


def test_convert_refuses_a_crafted_file_without_running_it(tmp_path):
    from torchrl_coach.runs.checkpoint import convert

    marker = tmp_path / "ran"
    path = craft(tmp_path / "checkpoint.pt", {"task": "plate-slide"}, marker)
    assert_armed(path, marker)
    with pytest.raises(CheckpointError, match="posix.system") as err:
        convert(path)
    assert "cannot be converted" in str(err.value)
    assert not marker.exists()


def test_generator_states_and_plain_meta_round_trip(tmp_path):
    g = torch.Generator().manual_seed(3)
    path = save_checkpoint(
        tmp_path / "c.pt",
        {"generators": [g.get_state()], "counts": {"single": 2}},
        {"task": "plate-slide", "policy_cells": [256, 128]},
    )
    payload, meta = load_checkpoint(path, {"task": "plate-slide"})
    assert torch.equal(payload["generators"][0], g.get_state())
    assert meta["policy_cells"] == [256, 128] and payload["counts"] == {"single": 2}
