"""The evaluation of many seeds at once (experiment.evaluate_stacked) against each run's evaluate."""

from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.envs import StepCounter, TransformedEnv

from torchrl_coach.envs import make_env
from torchrl_coach.modules.models import make_policy
from torchrl_coach.modules.stacked import StackedMLP
from torchrl_coach.runs.experiment import EVAL_SEED_OFFSET, evaluate, evaluate_stacked
from torchrl_coach.runs.many_seeds import VectorizedSteps, build_vectorized_run

ROOT = Path(__file__).resolve().parents[1]


def test_linear_layout_gives_each_runs_linear_bit_for_bit():
    # The thesis' policy on Meta-World: every layer has in * out >= 400.
    policies = []
    for seed in range(5):
        torch.manual_seed(seed)
        policies.append(make_policy(6, 4))
    net = StackedMLP(policies)
    layout = net.linear_layout()
    observations = torch.randn(20, 5, 6)
    for runs in (None, torch.tensor([4, 1, 2]), torch.tensor([3])):
        ids = list(range(5)) if runs is None else runs.tolist()
        for x in observations:
            got = net(net.select(layout, runs), x[ids].unsqueeze(-2)).squeeze(-2)
            for i, r in enumerate(ids):
                want = policies[r](TensorDict(observation=x[r]))["action"]
                assert torch.equal(got[i], want), (runs, r)


def recorded(env):
    """``env`` with every reset and step action it gets listed in ``env.calls``."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    calls = []
    reset, step = base._reset, base._step

    def _reset(tensordict=None, **kwargs):
        calls.append("reset")
        return reset(tensordict, **kwargs)

    def _step(tensordict):
        calls.append(tensordict["action"].clone())
        return step(tensordict)

    base._reset, base._step = _reset, _step
    env.calls = calls
    return env


def same_call(a, b):
    if isinstance(a, str) or isinstance(b, str):  # a reset
        return a == b if isinstance(a, str) and isinstance(b, str) else False
    return torch.equal(a, b)  # a step's action


def eval_envs(cfg, seeds):
    # Episodes of each run end at other steps, so runs leave the batch at other times:
    # run 0 at its step limit of 25, run 1 on "done" before its limit (a StepCounter
    # truncates at 15), run 2 at 60.
    envs = [
        make_env(
            cfg.env.name,
            seed=seed + EVAL_SEED_OFFSET,
            observation=cfg.observation,
            max_episode_steps=limit,
        )
        for seed, limit in zip(seeds, (25, 40, 60))
    ]
    envs[1] = TransformedEnv(envs[1], StepCounter(max_steps=15))
    return [recorded(env) for env in envs]


def test_stacked_evaluation_is_each_runs_evaluate():
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=["num_seeds=3", "seed=2", "env.max_episode_steps=40"])
    run = build_vectorized_run(cfg)
    try:
        steps = VectorizedSteps(run, 30)  # a few updates: policies that are not their init
        for _ in steps:
            pass
        steps.shutdown()
        singles, stacked = eval_envs(cfg, run.seeds), eval_envs(cfg, run.seeds)
        episodes = 2
        # Twice: the second evaluation goes on from where the first left each env.
        for _ in range(2):
            want = [
                evaluate(run.updater.policy_module(r), env, episodes)
                for r, env in enumerate(singles)
            ]
            got = evaluate_stacked(run.updater.policy, stacked, episodes)
            # The actions are each run's own, bit for bit (linear_layout), so are the
            # episodes: no tolerance.
            assert got == want
        assert len({res["episode_length"] for res in want}) == 3  # runs left at other steps
        for single, batched in zip(singles, stacked):
            assert len(single.calls) == len(batched.calls)
            assert all(same_call(a, b) for a, b in zip(single.calls, batched.calls))
            assert single.calls.count("reset") == 2 * episodes
    finally:
        run.close()
