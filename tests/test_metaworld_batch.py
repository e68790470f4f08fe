"""MetaWorldBatchEnv: N seeded Meta-World envs as one TorchRL env, bit-equal to SerialEnv."""

from functools import partial

import numpy as np
import pytest
import torch
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_coach.envs.metaworld import MetaWorldEnv, MetaWorldOracle
from torchrl_coach.envs.metaworld_batch import MetaWorldBatchEnv


@pytest.mark.parametrize("observation", ["relative", "absolute"])
def test_specs_and_shapes(observation):
    env = MetaWorldBatchEnv("drawer-open", seeds=[0, 1, 2], observation=observation)
    check_env_specs(env)
    td = env.rand_step(env.reset())
    dim = 6 if observation == "relative" else 9
    assert td["next", "observation"].shape == (3, dim)
    assert td["next", "state"].dtype == torch.float64
    assert td["next", "done"].shape == (3, 1)


@pytest.mark.parametrize("task", ["plate-slide", "drawer-open"])
def test_each_sub_env_is_the_serial_env_bit_for_bit(task):
    # The oracle's action with more noise in each sub-env: they succeed at different steps,
    # so episodes end (success or the short time limit) and reset one sub-env at a time.
    seeds = [3, 4, 5, 6]
    batch = MetaWorldBatchEnv(task, seeds=seeds, max_episode_steps=150)
    serial = SerialEnv(
        len(seeds), [partial(MetaWorldEnv, task, seed=s, max_episode_steps=150) for s in seeds]
    )
    noise = torch.tensor([[0.0], [0.2], [0.5], [1.0]])
    oracle = MetaWorldOracle(task)
    gen = torch.Generator().manual_seed(0)
    tb, ts = batch.reset(), serial.reset()
    partial_resets = 0
    for _ in range(400):
        action = oracle.action(tb) + noise * torch.randn(4, 4, generator=gen)
        action = action.clamp(-1, 1)
        tb["action"], ts["action"] = action.clone(), action.clone()
        db, tb = batch.step_and_maybe_reset(tb)
        ds, ts = serial.step_and_maybe_reset(ts)
        for got, want in ((db, ds), (tb, ts)):
            assert set(got.keys(True, True)) == set(want.keys(True, True))
            for key in want.keys(True, True):
                assert torch.equal(got[key], want[key]), key
        done = ds["next", "done"].view(-1)
        partial_resets += int(done.any() and not done.all())
    assert partial_resets > 0


def test_global_random_streams_and_sub_envs_untouched_until_used():
    torch_state, np_state = torch.random.get_rng_state(), np.random.get_state()[1].copy()
    env = MetaWorldBatchEnv("plate-slide", seeds=[0, 1])
    assert env._envs is None  # made at first use: a worker steps them where overlap=true
    env.reset()
    assert torch.equal(torch.random.get_rng_state(), torch_state)
    assert (np.random.get_state()[1] == np_state).all()


def test_bad_action_is_refused_before_any_sub_env_steps():
    env = MetaWorldBatchEnv("plate-slide", seeds=[0, 1, 2])
    td = env.reset()
    action = torch.zeros(3, 4)
    action[2, 1] = float("nan")
    with pytest.raises(ValueError, match="sub-env 2 is not finite"):
        env.step(td.set("action", action))
    assert all(e._t == 0 for e in env.envs)
    td = env.step(td.set("action", torch.zeros(3, 4)))  # still usable
    assert all(e._t == 1 for e in env.envs)
    with pytest.raises(ValueError, match=r"actions of shape \(3, 4\), got \(3, 3\)"):
        env.step(td.set("action", torch.zeros(3, 3)))


def test_bad_options_are_refused_when_built():
    with pytest.raises(ValueError, match="unknown observation"):
        MetaWorldBatchEnv("plate-slide", seeds=[0], observation="pixels")
    with pytest.raises(ValueError, match="max_episode_steps"):
        MetaWorldBatchEnv("plate-slide", seeds=[0], max_episode_steps=0)
    with pytest.raises(ValueError, match="pick-place"):
        MetaWorldBatchEnv("pick-place", seeds=[0])
    with pytest.raises(ValueError, match="at least one seed"):
        MetaWorldBatchEnv("plate-slide", seeds=[])
