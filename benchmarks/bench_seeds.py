"""Wall time of N seeds trained in one process, beside the bare environment loop.

    python benchmarks/bench_seeds.py                      # N = 1, 4, 16; 1000 steps per seed
    python benchmarks/bench_seeds.py --seeds 16 --steps 500 --method d_coach --parallel

For each N, in one process and one after the other:

* ``bare``: the same batched Meta-World envs with the same teacher transform
  (the oracle is queried at every step), stepped with random actions; no
  network, no learning. This is the floor any training loop pays.
* ``train``: the vectorized training loop (stacked policy acts, envs step,
  :class:`~torchrl_coach.trainers.vectorized.VectorizedCoachUpdater` updates), no evaluation.
* for N = 1 also ``plain``: the single-run recipe's loop (collector + ``CoachUpdater``).

Steps start at the beginning of training, where the teacher corrects most
steps (P_h ~ 0.9), so nearly every step makes a batch update in every seed:
the most expensive part of a training. ``torchrl._utils.timeit`` then shows
where the time of the largest N went.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import torch
from hydra import compose, initialize_config_dir
from torchrl._utils import timeit

from torchrl_coach.runs.experiment import build_run, make_collector
from torchrl_coach.trainers.vectorized import build_vectorized_run

CONFIGS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs")


def config(*overrides: str):
    with initialize_config_dir(os.path.abspath(CONFIGS), version_base="1.3"):
        return compose("train", overrides=list(overrides))


def bare(cfg, steps: int) -> float:
    """Seconds for ``steps`` steps of the batched envs + teacher, random actions."""
    run = build_vectorized_run(cfg)
    env, spec = run.env, run.env.action_spec
    td = env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        td["action"] = spec.rand()
        _, td = env.step_and_maybe_reset(td)
    elapsed = time.perf_counter() - start
    run.close()
    return elapsed


def train(cfg, steps: int) -> tuple[float, int]:
    """Seconds for ``steps`` steps of vectorized training; and the batch updates made."""
    run = build_vectorized_run(cfg)
    updater, env = run.updater, run.env
    td = env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        with timeit("vec/act"):
            td = updater.policy(td)
        with timeit("vec/env"):
            data, td = env.step_and_maybe_reset(td)
        with timeit("vec/update"):
            updater.step(data)
    elapsed = time.perf_counter() - start
    run.close()
    return elapsed, int(updater.counts["policy_batch"].sum())


def plain(cfg, steps: int) -> float:
    """Seconds for ``steps`` steps of the single-run loop of ``recipes/train.py``."""
    run = build_run(cfg)
    collector = make_collector(run, steps)
    start = time.perf_counter()
    for data in collector:
        run.updater.step(data)
    elapsed = time.perf_counter() - start
    collector.shutdown()
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 4, 16])
    parser.add_argument("--steps", type=int, default=1000, help="steps per seed")
    parser.add_argument("--method", default="bd_coach")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (config default 1)")
    parser.add_argument("--parallel", action="store_true", help="also time the bare ParallelEnv")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(args.threads)
    print(
        f"cores: {os.cpu_count()} | torch threads: {torch.get_num_threads()} | "
        f"method: {args.method} | steps per seed: {args.steps} | load avg: "
        f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}"
    )
    rows = []
    for n in args.seeds:
        # Each phase at the same thread count (closing a batched env raises it).
        torch.set_num_threads(args.threads)
        overrides = [f"method={args.method}", f"num_seeds={n}", "seed=0"]
        t_bare = bare(config(*overrides), args.steps)
        t_par = (
            bare(config(*overrides, "batched_env=parallel"), args.steps) if args.parallel else None
        )
        timeit.reset()
        t_train, updates = train(config(*overrides), args.steps)
        t_plain = plain(config(*overrides[:1], "seed=0"), args.steps) if n == 1 else None
        rows.append((n, t_bare, t_par, t_train, t_plain, updates))
        ms = 1e3 / args.steps
        print(
            f"N={n:3d}  bare {t_bare * ms:7.2f} ms/step"
            + (f"  bare-parallel {t_par * ms:7.2f}" if t_par is not None else "")
            + f"  train {t_train * ms:7.2f} ms/step  train/bare {t_train / t_bare:5.2f}"
            + f"  per seed-step {t_train * ms / n:6.2f} ms"
            + (f"  plain single run {t_plain * ms:7.2f} ms/step" if t_plain is not None else "")
            + f"  batch updates {updates / (n * args.steps):.0%} of seed-steps",
            flush=True,
        )
    print(
        f"\nwhere the time went (N={args.seeds[-1]}, ms per call / total s over {args.steps} steps):"
    )
    totals, per_call = timeit.todict(percall=False), timeit.todict(percall=True)
    for name in sorted(totals):
        print(f"  {name:28s} {per_call[name] * 1e3:8.3f} ms/call  {totals[name]:8.2f} s")
    plain_ms = next((r[4] for r in rows if r[4] is not None), None)
    print(
        "\n| N | bare loop (ms/step) | training (ms/step) | training / bare | N plain runs / vectorized |"
    )
    print("|---|---|---|---|---|")
    for n, t_bare, _, t_train, _, _ in rows:
        speedup = f"{n * plain_ms / t_train:.1f}x" if plain_ms is not None else "-"
        print(
            f"| {n} | {t_bare * 1e3 / args.steps:.2f} | {t_train * 1e3 / args.steps:.2f} | "
            f"{t_train / t_bare:.2f} | {speedup} |"
        )


if __name__ == "__main__":
    main()
