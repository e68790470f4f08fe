import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_coach.envs import make_env, make_oracle, task_family
from torchrl_coach.envs.metaworld import MetaWorldEnv

TASKS = ["plate-slide", "drawer-open", "button-press-topdown"]


@pytest.mark.parametrize("observation, dim", [("relative", 6), ("absolute", 9)])
def test_observation_layout(observation, dim):
    env = make_env("plate-slide", observation=observation, seed=0)
    check_env_specs(env)
    td = env.reset()
    state = td["state"].numpy()
    ee, obj, goal = state[0:3], state[4:7], state[36:39]
    expected = (
        np.concatenate([obj - ee, goal - obj])
        if observation == "relative"
        else np.concatenate([ee, obj, goal])
    )
    assert td["observation"].shape == (dim,) and td["observation"].dtype == torch.float32
    assert np.allclose(td["observation"].numpy(), expected, atol=1e-6)
    assert np.abs(goal).sum() > 0  # the goal is observable


@pytest.mark.parametrize("task", TASKS)
def test_oracle_solves_task_and_episode_ends_on_success(task):
    env = make_env(task, seed=1)
    oracle = make_oracle(task)
    td = env.reset()
    steps = 0
    while True:
        td["action"] = oracle.action(td)
        td = env.step(td)
        steps += 1
        if td["next", "done"]:
            break
        td = td["next"]
    assert td["next", "success"].item() and td["next", "terminated"].item()
    assert not td["next", "truncated"].item()
    assert steps < 500


def test_time_limit_and_new_goal_per_episode():
    env = make_env("plate-slide", seed=3, max_episode_steps=20)
    rollout = env.rollout(100, break_when_any_done=False)  # random actions: no success
    done = rollout["next", "done"].squeeze(-1)
    assert done.nonzero().squeeze(-1).tolist()[:2] == [19, 39]
    assert rollout["next", "truncated"].squeeze(-1)[19]
    goals = [env.reset()["state"][36:39] for _ in range(3)]
    assert not torch.allclose(goals[0], goals[1]) and not torch.allclose(goals[1], goals[2])


def test_same_seed_same_episode():
    a, b = make_env("drawer-open", seed=7), make_env("drawer-open", seed=7)
    torch.manual_seed(0)
    ra = a.rollout(30)
    torch.manual_seed(0)
    rb = b.rollout(30)
    assert torch.equal(ra["next", "state"], rb["next", "state"])


def test_aliases_and_unknown_task():
    assert MetaWorldEnv("plate-slide-v2").task == "plate-slide"
    assert MetaWorldEnv("button_press_topdown-v3").task == "button-press-topdown"
    with pytest.raises(ValueError, match="choose one of"):
        task_family("plate-slide-side")
    with pytest.raises(ValueError, match="observation"):
        make_env("plate-slide", observation="pixels")


def test_bad_action_is_refused_without_stepping():
    env = make_env("plate-slide", seed=0)
    td = env.reset()
    before = env._env.data.qpos.copy()
    for bad in (torch.full((4,), float("nan")), torch.zeros(3)):
        td["action"] = bad
        with pytest.raises(ValueError, match="action"):
            env.step(td)
    assert np.array_equal(env._env.data.qpos, before)
    td["action"] = torch.zeros(4)
    env.step(td)  # still usable
