"""Wall time of one evaluation of N seeds: stacked (``evaluate_stacked``) against one seed after
the other (``evaluate`` per seed), as the many-seeds recipe evaluates at every ``eval_interval``.

    python benchmarks/bench_eval_seeds.py --seeds 16 --episodes 5 --repeats 3
    python benchmarks/bench_eval_seeds.py --seeds 16 --set env.max_episode_steps=100

Two identical runs are built (same seeds: same policies, same eval envs); in each
repetition one is evaluated one seed after the other and the other stacked, in
alternating order, so that a change of the machine's load touches both alike. The
policies are the untrained ones of the config (plate-slide's policies rarely succeed
then: most episodes run the full ``max_episode_steps``). Both evaluations make the same
env calls, so the two runs' envs stay in step and each repetition must give the same
results both ways (checked, printed). Every line states the load average; the summary
gives the median and the range over the repetitions.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from bench_seeds import config, load  # beside this file

from torchrl_coach.runs.experiment import evaluate, evaluate_stacked
from torchrl_coach.runs.many_seeds import VectorizedRun, build_vectorized_run


def sequential(run: VectorizedRun, episodes: int) -> list[dict[str, float]]:
    n = len(run.seeds)
    return [evaluate(run.updater.policy_module(r), run.eval_envs[r], episodes) for r in range(n)]


def stacked(run: VectorizedRun, episodes: int) -> list[dict[str, float]]:
    return evaluate_stacked(run.updater.policy, run.eval_envs, episodes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--set", nargs="*", default=[], help="config overrides")
    args = parser.parse_args()
    torch.set_num_threads(1)  # the recipe's num_threads
    cfg = config(f"num_seeds={args.seeds}", *args.set)
    runs = {"sequential": build_vectorized_run(cfg), "stacked": build_vectorized_run(cfg)}
    evaluations = {"sequential": sequential, "stacked": stacked}
    times: dict[str, list[float]] = {name: [] for name in runs}
    print(f"{args.seeds} seeds x {args.episodes} episodes, {cfg.env.name}, torch threads 1")
    try:
        for k in range(args.repeats):
            order = list(runs) if k % 2 == 0 else list(reversed(runs))
            results = {}
            for name in order:
                start = time.perf_counter()
                results[name] = evaluations[name](runs[name], args.episodes)
                times[name].append(time.perf_counter() - start)
                steps = sum(r["episode_length"] for r in results[name]) * args.episodes
                print(
                    f"repeat {k}: {name:10s} {times[name][-1]:7.2f} s "
                    f"({int(steps)} env steps; load {load()})"
                )
            same = results["sequential"] == results["stacked"]
            print(f"repeat {k}: same results both ways: {same}")
    finally:
        for run in runs.values():
            run.close()
    for name, values in times.items():
        print(
            f"{name:10s} median {statistics.median(values):7.2f} s "
            f"(range {min(values):.2f} - {max(values):.2f})"
        )
    ratios = [a / b for a, b in zip(times["sequential"], times["stacked"])]
    print(
        f"sequential / stacked: median {statistics.median(ratios):.2f} "
        f"(range {min(ratios):.2f} - {max(ratios):.2f}); load {load()}"
    )


if __name__ == "__main__":
    main()
