"""Many seeds with overlap=true (envs and oracles in a worker, or split between the worker
and this process) and eval_worker=true (the evaluations in a child process) train and log
exactly as in one process."""

import csv
import sys
from pathlib import Path

import forked
import pytest
import torch

from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.tracking import AGGREGATE_PREFIX, read_scalars

ROOT = Path(__file__).resolve().parents[1]


def train(run_dir: Path, *overrides: str) -> None:
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"hydra.run.dir={run_dir}"]
    cmd += ["progress=false", "logger=csv", *overrides]
    proc = forked.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(f)]


def assert_same_tensors(a, b, where=""):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same_tensors(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_tensors(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    else:
        assert a == b, where


@pytest.mark.parametrize("method", ["bd_coach", "d_coach"])
def test_overlapped_seeds_train_exactly_as_in_one_process(tmp_path, method):
    # Three seeds: at most steps some, not all, runs update (the padded and the gathered
    # updates both run). Episodes of 60 steps: resets go through the worker.
    common = [f"method={method}", "num_seeds=3", "seed=5", "total_steps=240"]
    common += ["eval_interval=120", "eval_episodes=1", "env.max_episode_steps=60"]
    variants = {  # one process; envs and evaluations in children; the envs split
        "one": ["overlap=false", "eval_worker=false"],
        "children": ["overlap=true", "eval_worker=true", "envs_in_process=0"],
        "split": ["overlap=true", "eval_worker=false", "envs_in_process=1"],
    }
    for name, overrides in variants.items():
        train(tmp_path / name, *common, *overrides)
    one = tmp_path / "one"
    assert list(read_scalars(one, prefix=AGGREGATE_PREFIX)) == [120, 240]
    for two in (tmp_path / "children", tmp_path / "split"):
        # the aggregate across seeds (the folder's own logs), then each seed's
        for logs in (one / "logs", *(one / f"seed_{seed}" / "logs" for seed in (5, 6, 7))):
            scalars = sorted(logs.rglob("*.csv"))
            assert scalars, logs
            for path in (p for p in scalars if "wall_time" not in p.name):
                assert rows(path) == rows(two / path.relative_to(one)), path
        for seed in (5, 6, 7):
            assert list(read_scalars(one / f"seed_{seed}", prefix="eval/")) == [120, 240]
            assert read_scalars(one / f"seed_{seed}", prefix="episode/")  # episodes ended
            models = [
                torch.load(d / f"seed_{seed}" / "models.pt", weights_only=True) for d in (one, two)
            ]
            assert_same_tensors(models[0]["payload"], models[1]["payload"])
        # The whole state: networks, Adam moments, buffers, sampling and teacher streams.
        states = [load_checkpoint(d / "checkpoint.pt")[0] for d in (one, two)]
        assert states[0]["step"] == 240
        assert_same_tensors(states[0], states[1], two.name)
