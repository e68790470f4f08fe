"""N Meta-World envs stepped as TorchRL's SerialEnv and as one MetaWorldBatchEnv.

    python benchmarks/bench_batch_env.py --seeds 16 --steps 500 --repeats 3

Both step the same N seeded envs of the task through the same states (tested in
``tests/test_metaworld_batch.py``). In each repetition, side by side, ms per step of
the N envs with ``step_and_maybe_reset`` (each sub-env resets when its episode ends):

* ``random``: uniform random actions (the bare loop of ``bench_seeds.py``);
* ``oracle``: the task's scripted policy acting, clipped to the action box: its
  episodes end at success and reset, as a learned policy's do.

The raw Meta-World steps of the same envs (no TorchRL) are timed too, as the floor, and
one raw Meta-World reset, which every episode's end costs.
Prints the ratio SerialEnv / batch env per repetition and their median and range.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from functools import partial

import numpy as np
import torch
from torchrl.envs import EnvBase, SerialEnv

from torchrl_coach.envs.metaworld import MetaWorldEnv, MetaWorldOracle
from torchrl_coach.envs.metaworld_batch import MetaWorldBatchEnv


def timed_steps(env: EnvBase, steps: int, act) -> float:
    """ms per step of ``env.step_and_maybe_reset`` with ``act(td)`` choosing the actions."""
    td = env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        td["action"] = act(td)
        _, td = env.step_and_maybe_reset(td)
    return (time.perf_counter() - start) / steps * 1e3


def raw_steps(envs: list[MetaWorldEnv], steps: int, rng: np.random.Generator) -> float:
    """ms per step of the bare Meta-World envs with random actions, resets included."""
    for env in envs:
        env.raw_reset()
    start = time.perf_counter()
    for _ in range(steps):
        for env in envs:
            _, _, success, truncated = env.raw_step(rng.uniform(-1, 1, 4))
            if success or truncated:
                env.raw_reset()
    return (time.perf_counter() - start) / steps * 1e3


def raw_reset_ms(envs: list[MetaWorldEnv]) -> float:
    """ms per reset of one bare Meta-World env (each of ``envs`` reset 5 times)."""
    start = time.perf_counter()
    for _ in range(5):
        for env in envs:
            env.raw_reset()
    return (time.perf_counter() - start) / (5 * len(envs)) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="plate-slide")
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
    seeds = list(range(args.seeds))
    serial = SerialEnv(len(seeds), [partial(MetaWorldEnv, args.task, seed=s) for s in seeds])
    batch = MetaWorldBatchEnv(args.task, seeds=seeds)
    raw = [MetaWorldEnv(args.task, seed=s) for s in seeds]
    oracle = MetaWorldOracle(args.task)
    spec = batch.action_spec
    actors = {
        "random": lambda td: spec.rand(),
        "oracle": lambda td: oracle.action(td).clamp(-1.0, 1.0),
    }
    rng = np.random.default_rng(0)
    print(f"{args.task}, N={args.seeds}, {args.steps} steps per phase", flush=True)
    rows: dict[str, list[float]] = {}
    for rep in range(args.repeats):
        line = []
        for name, act in actors.items():
            t_serial = timed_steps(serial, args.steps, act)
            t_batch = timed_steps(batch, args.steps, act)
            rows.setdefault(f"{name}: SerialEnv", []).append(t_serial)
            rows.setdefault(f"{name}: MetaWorldBatchEnv", []).append(t_batch)
            rows.setdefault(f"{name}: SerialEnv / batch", []).append(t_serial / t_batch)
            line.append(f"{name} serial {t_serial:.2f} batch {t_batch:.2f} ms")
        t_raw = raw_steps(raw, args.steps, rng)
        t_reset = raw_reset_ms(raw)
        rows.setdefault("random: raw Meta-World steps", []).append(t_raw)
        rows.setdefault("one raw Meta-World reset", []).append(t_reset)
        print(
            f"rep {rep + 1}: " + " | ".join(line) + f" | raw {t_raw:.2f} ms"
            f" | one reset {t_reset:.2f} ms",
            flush=True,
        )
    print("\nmedian [min-max] over the repetitions (ms per step of the N envs, or ratio):")
    for name, values in rows.items():
        print(
            f"  {name:32s} {statistics.median(values):7.2f} [{min(values):.2f}-{max(values):.2f}]"
        )


if __name__ == "__main__":
    main()
