"""Steps per second of the training loop against the bare Meta-World loop.

In one run, on the same task and seed, for the feedback-heavy first steps:

1. the bare loop: Meta-World's own env stepped with its scripted policy, no
   TorchRL, no learning;
2. the full BD-COACH training loop of ``recipes/train.py`` (collector, teacher
   transform, corrections buffer, single and batch updates);
3. the same with D-COACH.

Prints steps/s of each, the ratios (2)/(1) and (3)/(1) in time per step, and
where the time of (2) goes (torchrl's ``timeit``).

    python benchmarks/bench_training_loop.py --steps 10000
"""

from __future__ import annotations

import argparse
import time

import torch
from hydra import compose, initialize_config_dir
from torchrl._utils import timeit

from torchrl_coach.envs.metaworld import METAWORLD_TASKS
from torchrl_coach.experiment import build_run, make_collector

CONFIGS = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs")


def bare_loop(task: str, steps: int, seed: int) -> float:
    import metaworld.policies as policies
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    name, policy_name = METAWORLD_TASKS[task]
    env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{name}-goal-observable"](seed=seed)
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    oracle = getattr(policies, policy_name)()
    obs, _ = env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        obs, _, _, truncated, info = env.step(oracle.get_action(obs))
        if truncated or info["success"]:
            obs, _ = env.reset()
    return steps / (time.perf_counter() - start)


def training_loop(method: str, task_cfg: str, steps: int, seed: int, profile: bool) -> float:
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[f"method={method}", f"env={task_cfg}", f"seed={seed}", "progress=false"],
        )
    run = build_run(cfg)
    collector = make_collector(run, steps)
    timeit.erase()
    start = time.perf_counter()
    iterator = iter(collector)
    for _ in range(steps):
        with timeit("collector (env + teacher + policy)"):
            data = next(iterator)
        with timeit("updater.step"):
            run.updater.step(data)
    rate = steps / (time.perf_counter() - start)
    collector.shutdown()
    if profile:
        timeit.print(prefix=f"  [{method}]")
    print(f"  [{method}] updates: {run.updater.counts}, feedback rate {run.teacher.feedback_rate:.1%}")
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--task", default="plate-slide")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    task_cfg = args.task.replace("-", "_")
    print(f"{args.steps} steps of {args.task}, seed {args.seed}, torch threads {args.threads}")
    bare = bare_loop(args.task, args.steps, args.seed)
    bd = training_loop("bd_coach", task_cfg, args.steps, args.seed, profile=True)
    d = training_loop("d_coach", task_cfg, args.steps, args.seed, profile=True)
    print(f"(1) bare Meta-World loop with oracle : {bare:8.1f} steps/s")
    print(f"(2) BD-COACH training loop           : {bd:8.1f} steps/s")
    print(f"(3) D-COACH training loop            : {d:8.1f} steps/s")
    print(f"time per step (2)/(1) = {bare / bd:.2f}x   (target <= 5x)")
    print(f"time per step (3)/(1) = {bare / d:.2f}x")


if __name__ == "__main__":
    main()
