"""Envs split between the env worker and this process step as one batched env does."""

from __future__ import annotations

from functools import partial

import pytest
import torch

from torchrl_coach.envs import make_oracle
from torchrl_coach.envs.env_split import SplitEnvStepper
from torchrl_coach.envs.env_worker import EnvWorker, LocalEnvStepper
from torchrl_coach.envs.metaworld_batch import MetaWorldBatchEnv

TASK, SEEDS = "plate-slide", [3, 4, 5]


def factory(seeds: list[int]) -> partial:
    # short episodes: resets happen in both parts within the test's steps
    return partial(MetaWorldBatchEnv, TASK, seeds=seeds, max_episode_steps=15)


def test_split_envs_step_as_one_batched_env():
    oracle = make_oracle(TASK)
    template = factory(SEEDS)().fake_tensordict()
    whole = LocalEnvStepper(factory(SEEDS)(), template, oracle=oracle)
    worker = EnvWorker(factory(SEEDS[:2]), template[:2], oracle=oracle)
    split = SplitEnvStepper(
        worker, LocalEnvStepper(factory(SEEDS[2:])(), template[2:], oracle=oracle)
    )
    try:
        assert split.computes_oracle and split.rows == 2
        assert (split.reset() == whole.reset()).all()
        generator = torch.Generator().manual_seed(0)
        dones = 0
        for t in range(40):
            action = torch.rand(3, 4, generator=generator) * 2 - 1
            if t == 7:  # a non-finite action: refused before any env moves
                bad = action.clone()
                bad[2, 1] = float("nan")
                with pytest.raises(ValueError, match="action of env 2 is not finite"):
                    split.send_step(bad)
            split.send_step(action)
            whole.send_step(action)
            (next_a, root_a), (next_b, root_b) = split.recv_step(), whole.recv_step()
            assert (next_a == next_b).all() and (root_a == root_b).all(), t
            dones += int(next_b["done"].sum())
        assert dones >= 3  # episodes ended, in the worker's envs and in this process'
    finally:
        split.close()
        whole.close()


def test_a_failed_step_here_leaves_the_worker_idle():
    template = factory(SEEDS)().fake_tensordict()
    worker = EnvWorker(factory(SEEDS[:2]), template[:2])
    local = LocalEnvStepper(factory(SEEDS[2:])(), template[2:])
    split = SplitEnvStepper(worker, local)
    try:
        split.reset()

        def refuse(*args, **kwargs):
            raise RuntimeError("this process' env failed")

        local.recv_step = refuse
        split.send_step(torch.zeros(3, 4))
        with pytest.raises(RuntimeError, match="this process' env failed"):
            split.recv_step()
        worker.send_step(torch.zeros(2, 4))  # the worker took its answer and is idle
        worker.recv_step()
    finally:
        split.close()
