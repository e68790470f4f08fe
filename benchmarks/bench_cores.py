"""How much work two of this machine's cores do at once, against one.

    python benchmarks/bench_cores.py --repeats 3

``overlap=true`` puts the envs on one core and the updates on another. That halves a
step only where two busy cores each run as fast as one alone. Two logical CPUs of one
physical core (SMT), or cores whose shared cache and memory bandwidth the work fills,
slow each other down, and the step then costs more than the larger half. This script
measures it with the training's own work, each process pinned to a CPU of its own
(``os.sched_setaffinity``):

* ``env``: the 16 envs of a many-seeds run (one ``MetaWorldBatchEnv``, plate-slide),
  stepped with random actions;
* ``updates``: BD-COACH's updates of a corrected step of 16 stacked runs (human-model
  update, then the policies' batch update on its labels; mini-batches of 20), on
  one thread.

For each pairing, each side runs alone on its CPU, then both at once, each counting its
steps over the same seconds after a common start; the slowdown is the time per step at
once over alone. ``throughput`` is the work both did at once, in units of one side
alone on one CPU: 2.0 where the two CPUs are independent, 1.0 where they are one.
``overlap=true`` cannot beat ``max(env, updates) x slowdown`` per step.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
import warnings
from collections.abc import Callable

import torch
from bench_seeds import spread

SEEDS = 16
BATCH = 20


def env_work() -> Callable[[], None]:
    from torchrl_coach.envs.metaworld_batch import MetaWorldBatchEnv

    env = MetaWorldBatchEnv("plate-slide", seeds=list(range(SEEDS)))
    spec, state = env.action_spec, {"td": env.reset()}

    def step() -> None:
        td = state["td"]
        td["action"] = spec.rand()
        _, state["td"] = env.step_and_maybe_reset(td)

    return step


def update_work() -> Callable[[], None]:
    from torchrl_coach.modules.models import make_human_model, make_policy
    from torchrl_coach.modules.stacked import StackedMLP
    from torchrl_coach.objectives.corrective import policy_loss_from_human_model
    from torchrl_coach.objectives.human_model import human_model_loss
    from torchrl_coach.trainers.masked_adam import MaskedAdam

    torch.manual_seed(0)
    human_models = StackedMLP([make_human_model(6, 4, num_cells=[512, 512]) for _ in range(SEEDS)])
    policies = StackedMLP([make_policy(6, 4, num_cells=[256, 128]) for _ in range(SEEDS)])
    hm_adam, pol_adam = (
        MaskedAdam(human_models.params, lr=1e-3),
        MaskedAdam(policies.params, lr=1e-3),
    )
    runs = torch.arange(SEEDS)
    obs, action = torch.randn(SEEDS, BATCH, 6), torch.rand(SEEDS, BATCH, 4) * 2 - 1
    feedback = torch.randint(-1, 2, (SEEDS, BATCH, 4)).float()
    bounds = {"error_magnitude": torch.tensor(0.1), "low": -1.0, "high": 1.0, "run_dims": 1}

    def step() -> None:
        leaves = human_models.leaves(None)
        loss = human_model_loss(human_models(leaves, obs, action), feedback, run_dims=1)
        hm_adam.step(runs, torch.autograd.grad(loss.sum(), leaves), stacked=True)
        leaves = policies.leaves(None)
        loss = policy_loss_from_human_model(
            policies(leaves, obs),
            human_model=lambda a: human_models(human_models.params, obs, a),
            **bounds,
        )
        pol_adam.step(runs, torch.autograd.grad(loss.sum(), leaves), stacked=True)

    return step


WORK = {"env": env_work, "updates": update_work}


def _child(name: str, cpu: int, seconds: float, barrier, results) -> None:
    os.sched_setaffinity(0, {cpu})
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    step = WORK[name]()
    for _ in range(5):  # warm-up: caches, allocator, lazily made sub-envs
        step()
    barrier.wait()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        steps += 1
    results.put((name, cpu, (time.perf_counter() - start) / steps))


def timed(jobs: list[tuple[str, int]], seconds: float) -> dict[tuple[str, int], float]:
    """Seconds per step of each ``(work, cpu)`` job, all started together."""
    ctx = mp.get_context("spawn")  # a fresh interpreter: no state shared with this one
    barrier, results = ctx.Barrier(len(jobs)), ctx.Queue()
    procs = [ctx.Process(target=_child, args=(n, c, seconds, barrier, results)) for n, c in jobs]
    for p in procs:
        p.start()
    out = {}
    for _ in procs:
        name, cpu, per_step = results.get(timeout=600)
        out[(name, cpu)] = per_step
    for p in procs:
        p.join()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=8.0, help="timed seconds per phase")
    args = parser.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        parser.error(f"needs two CPUs, this process may use {cpus}")
    a, b = cpus[:2]
    print(
        f"CPUs {a} and {b} of {os.cpu_count()} | {SEEDS} seeds | {args.seconds} s per phase | "
        f"load avg: {' '.join(f'{x:.1f}' for x in os.getloadavg())}",
        flush=True,
    )
    pairings = [("env", "env"), ("env", "updates")]
    rows: dict[str, list[float]] = {}
    for rep in range(args.repeats):
        for first, second in pairings:
            alone = {**timed([(first, a)], args.seconds), **timed([(second, b)], args.seconds)}
            both = timed([(first, a), (second, b)], args.seconds)
            line, throughput = f"rep {rep + 1} {first} + {second}:", 0.0
            for job in ((first, a), (second, b)):
                slowdown = both[job] / alone[job]
                throughput += 1.0 / slowdown
                key = f"{first} + {second} | {job[0]} on CPU {job[1]}"
                rows.setdefault(f"{key} alone (ms)", []).append(alone[job] * 1e3)
                rows.setdefault(f"{key} at once (ms)", []).append(both[job] * 1e3)
                rows.setdefault(f"{key} slowdown", []).append(slowdown)
                line += (
                    f"  {job[0]}@{job[1]} {alone[job] * 1e3:6.2f} alone, "
                    f"{both[job] * 1e3:6.2f} ms at once ({slowdown:4.2f}x)"
                )
            rows.setdefault(f"{first} + {second} | throughput (one CPU = 1)", []).append(throughput)
            print(f"{line}  throughput {throughput:4.2f}", flush=True)
    print(f"\nmedian [min-max] over {args.repeats} repetitions")
    for key, values in rows.items():
        print(f"  {key:58s} {spread(values)}")


if __name__ == "__main__":
    main()
