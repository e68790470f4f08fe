"""Many-seeds updates alone, in one thread against the runs split over several threads.

    python benchmarks/bench_update_threads.py --seeds 16 --threads 2 --repeats 5

Two ``VectorizedCoachUpdater``s of the same ``N`` runs (the thesis' networks, Meta-World's
observation and action sizes), one with ``update_threads=1``, one with ``--threads``,
step the same time steps, every run corrected at every step (the thesis' teacher corrects
about 85 % of the first steps), in alternating chunks of ``--steps`` steps so that the
machine's drift touches both alike. No env steps here: this is what the threads save
where the updates have the cores to themselves. With ``overlap=true`` the env worker
needs one core of its own; there ``python benchmarks/bench_overlap_floor.py --seeds 16
--set update_threads=2 --against update_threads=1`` times the whole loop. Prints each
chunk pair's ms per step and the ratio, the median and range, and whether both
updaters ended with the same state, bit for bit.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
from bench_seeds import same_state
from tensordict import TensorDict

from torchrl_coach import make_human_model, make_policy
from torchrl_coach.trainers.vectorized import StackedCorrectionBuffer, VectorizedCoachUpdater

OBS, ACT = 9, 4  # the thesis' Meta-World observation and action


def make_updater(method: str, runs: int, threads: int) -> VectorizedCoachUpdater:
    torch.manual_seed(0)
    policies = [make_policy(OBS, ACT, num_cells=[256, 128]) for _ in range(runs)]
    human_models = [make_human_model(OBS, ACT, num_cells=[512, 512]) for _ in range(runs)]
    generators = [torch.Generator().manual_seed(s) for s in range(runs)]
    return VectorizedCoachUpdater(
        method,
        policies=policies,
        human_models=human_models if method == "bd_coach" else None,
        buffer=StackedCorrectionBuffer(runs, 30000, batch_size=20, generators=generators),
        error_magnitude=0.1,
        update_threads=threads,
    )


def time_steps(runs: int, generator: torch.Generator, steps: int) -> list[TensorDict]:
    out = []
    for _ in range(steps):
        step = TensorDict(
            observation=torch.randn(runs, OBS, generator=generator),
            action=torch.rand(runs, ACT, generator=generator) * 2 - 1,
            batch_size=[runs],
        )
        feedback = torch.randint(-1, 2, (runs, ACT), generator=generator).float()
        feedback[:, 0] = 1.0  # every run corrected
        step["next", "feedback"] = feedback
        out.append(step)
    return out


def per_step(updater: VectorizedCoachUpdater, steps: list[TensorDict]) -> float:
    start = time.perf_counter()
    for step in steps:
        updater.step(step.clone())
    return (time.perf_counter() - start) / len(steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--method", default="bd_coach", choices=("bd_coach", "d_coach"))
    parser.add_argument("--steps", type=int, default=50, help="steps of each chunk")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    one = make_updater(args.method, args.seeds, 1)
    many = make_updater(args.method, args.seeds, args.threads)
    generator = torch.Generator().manual_seed(1)
    warm_up = time_steps(args.seeds, generator, 30)  # the buffers fill past a mini-batch
    per_step(one, warm_up), per_step(many, warm_up)
    print(
        f"cores: {os.cpu_count()} | {args.method} | {args.seeds} runs | update_threads 1 "
        f"against {many.update_threads} | chunks of {args.steps} steps | load avg: "
        + " ".join(f"{x:.1f}" for x in os.getloadavg()),
        flush=True,
    )
    table: dict[str, list[float]] = {"1 thread": [], f"{args.threads} threads": [], "ratio": []}
    for rep in range(args.repeats):
        steps = time_steps(args.seeds, generator, args.steps)
        a, b = per_step(one, steps), per_step(many, steps)
        for key, value in zip(table, (a * 1e3, b * 1e3, a / b)):
            table[key].append(value)
        print(
            f"rep {rep + 1}: 1 thread {a * 1e3:6.2f} ms/step  {args.threads} threads "
            f"{b * 1e3:6.2f} ms/step  1 thread / {args.threads} threads {a / b:.2f}",
            flush=True,
        )
    print(f"\nmedian [min-max] over {args.repeats} repetitions:")
    for key, values in table.items():
        print(f"  {key:12s} {statistics.median(values):7.2f} [{min(values):.2f}-{max(values):.2f}]")
    print(f"final states equal, bit for bit: {same_state(one, many)}")
    many.close()


if __name__ == "__main__":
    main()
