"""How well Table 4.1's policy network imitates a KUKA strategy given whole-action labels.

Before a strategy is handed to a COACH teacher (who gives only signs, and only now and then),
it should be learnable at all: DAgger with every visited state labelled by the strategy, and
generous training, is the upper bound of what the policy network gets out of that strategy.
Per strategy and seed: ``--iterations`` DAgger rounds of ``--episodes`` episodes (the
strategy acts with probability ``0.5 ** i`` per step in round ``i``, the policy otherwise),
after each round ``--adam-steps`` Adam steps (batch 256, lr 1e-3) on the whole aggregate,
then ``--episodes`` greedy test episodes of the policy alone. Prints one line per round and
the mean and range of the test success over seeds, per round; first, each strategy on its own
on seeds 0-59, undisturbed and with ``disturbance=1``: successes, steps per episode and
reversals of its command per episode (a sign change of an action component between two
steps, where both exceed 0.05).

    python benchmarks/kuka_strategy_imitation.py --task kuka-park-box --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torchrl.envs.utils import step_mdp

from torchrl_coach.envs import make_env, make_oracle
from torchrl_coach.envs.kuka import make_kuka_env
from torchrl_coach.envs.kuka.oracles import STRATEGIES
from torchrl_coach.modules.models import make_policy


def episode(env, oracle, net, beta: float, rng: np.random.Generator, data: list | None) -> bool:
    """One episode; the strategy acts with probability ``beta`` per step. Returns success."""
    td = env.reset()
    while True:
        expert = oracle.action(td)
        with torch.no_grad():
            own = net(td["observation"])
        if data is not None:
            data.append((td["observation"].clone(), expert.clone()))
        td["action"] = (expert if rng.random() < beta else own).clamp(-1.0, 1.0)
        td = env.step(td)
        if td["next", "done"].item():
            return bool(td["next", "success"].item())
        td = step_mdp(td)


def strategy_alone(task: str, strategy: str) -> str:
    """The strategy acting alone on seeds 0-59, undisturbed and with ``disturbance=1``."""
    oracle = make_oracle(task, strategy=strategy)
    counts = {}
    for disturbance in (0.0, 1.0):
        env = make_kuka_env(task, seed=0, disturbance=disturbance)
        wins, steps, reversals = [], 0, 0
        for seed in range(60):
            env.set_seed(seed)
            oracle.reset()
            rollout = env.rollout(
                env.max_episode_steps, policy=lambda td: td.set("action", oracle.action(td))
            )
            wins.append(bool(rollout[-1]["next", "success"]))
            a = rollout["action"].numpy()
            signs = np.sign(np.where(np.abs(a) > 0.05, a, 0.0))
            reversals += int((signs[1:] * signs[:-1] < 0).sum())
            steps += len(a)
        counts[disturbance] = (sum(wins[:20]), sum(wins), steps / 60, reversals / 60)
    (first, all_, steps, reversals), disturbed = counts[0.0], counts[1.0][1]
    return (
        f"{task} {strategy:8s} alone: seeds 0-19 {first}/20, 0-59 {all_}/60, 0-59 disturbed "
        f"{disturbed}/60; {steps:.1f} steps and {reversals:.1f} reversals per episode (undisturbed)"
    )


def run(task: str, strategy: str, seed: int, args: argparse.Namespace) -> list[float]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    oracle = make_oracle(task, strategy=strategy)
    env = make_env(task, seed=seed, observation_norm=True)
    test_env = make_env(task, seed=10_000 + seed, observation_norm=True)
    net = make_policy(env.observation_spec["observation"].shape[-1], 2).module
    optim = torch.optim.Adam(net.parameters(), lr=1e-3)
    data: list = []
    successes = []
    start = time.perf_counter()
    for i in range(args.iterations):
        beta = 0.5**i
        for _ in range(args.episodes):
            episode(env, oracle, net, beta, rng, data)
        x = torch.stack([d[0] for d in data])
        y = torch.stack([d[1] for d in data])
        for _ in range(args.adam_steps):
            idx = torch.randint(len(x), (256,))
            loss = ((net(x[idx]) - y[idx]) ** 2).mean()
            optim.zero_grad()
            loss.backward()
            optim.step()
        with torch.no_grad():
            fit = float(((net(x) - y) ** 2).mean())
        wins = sum(episode(test_env, oracle, net, 0.0, rng, None) for _ in range(args.episodes))
        successes.append(wins / args.episodes)
        print(
            f"{task} {strategy:8s} seed {seed} round {i + 1}: {len(x):6d} labels, "
            f"mse {fit:.4f}, test success {wins}/{args.episodes} "
            f"({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
    return successes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--task", default="kuka-park-box", choices=["kuka-push-box", "kuka-park-box"]
    )
    parser.add_argument(
        "--strategies", nargs="+", default=sorted(STRATEGIES), choices=sorted(STRATEGIES)
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--adam-steps", type=int, default=3000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for strategy in args.strategies:
        print(strategy_alone(args.task, strategy), flush=True)
    results = {s: [run(args.task, s, seed, args) for seed in args.seeds] for s in args.strategies}
    print(f"\n{args.task}: test success per round, mean [min, max] over seeds {args.seeds}")
    for strategy, rows in results.items():
        table = np.array(rows)
        cells = [
            f"{m:.2f} [{lo:.1f}, {hi:.1f}]"
            for m, lo, hi in zip(table.mean(0), table.min(0), table.max(0), strict=True)
        ]
        print(f"  {strategy:8s} " + "  ".join(cells))


if __name__ == "__main__":
    main()
