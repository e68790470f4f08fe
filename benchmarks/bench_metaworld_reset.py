"""Meta-World's own reset against the lean one MetaWorldEnv installs.

    python benchmarks/bench_metaworld_reset.py --resets 100 --repeats 5

``SawyerXYZEnv.reset`` runs the task's ``reset_model()`` twice, the first time on the
state the episode ended in, before ``mj_resetData`` wipes what that call simulated;
:class:`~torchrl_coach.envs.metaworld.LeanReset` skips the first call's hand reset
(50 x 5 physics substeps) and leaves the rest as it is: the same states bit for bit
(``tests/test_metaworld.py``). In each repetition, for each task, both resets are timed on
one env in alternating turns, each reset after a random number (0-99) of random steps
(not timed), so that both start from the same kind of states and the machine's drift
touches both alike. One env step is timed as well, for scale.
Prints ms per reset, median [min-max] over the repetitions, and the ratio stock / lean.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

import numpy as np

from torchrl_coach.envs.metaworld import METAWORLD_TASKS, MetaWorldEnv


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def turns(env: MetaWorldEnv, resets: int, rng: np.random.Generator) -> dict[str, float]:
    """ms per reset, stock and lean, and ms per step, over ``resets`` resets of each."""
    mw = env._env
    kinds = {"stock": lambda: type(mw).reset(mw), "lean": mw.reset}
    spent = dict.fromkeys(kinds, 0.0)
    steps, step_time = 0, 0.0
    env.raw_reset()
    for _ in range(resets):
        for name, reset in kinds.items():
            for _ in range(rng.integers(0, 100)):
                begin = time.perf_counter()
                env.raw_step(rng.uniform(-1, 1, 4))
                step_time += time.perf_counter() - begin
                steps += 1
            begin = time.perf_counter()
            reset()
            spent[name] += time.perf_counter() - begin
    out = {name: 1e3 * t / resets for name, t in spent.items()}
    out["step"] = 1e3 * step_time / max(steps, 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--resets", type=int, default=100, help="resets of each kind per repetition"
    )
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    rng = np.random.default_rng(0)
    envs = {task: MetaWorldEnv(task, seed=0) for task in METAWORLD_TASKS}
    print(f"resets per kind and repetition: {args.resets} | load avg: {load()}", flush=True)
    table: dict[str, dict[str, list[float]]] = {t: {} for t in envs}
    for rep in range(args.repeats):
        for task, env in envs.items():
            for name, ms in turns(env, args.resets, rng).items():
                table[task].setdefault(name, []).append(ms)
            row = table[task]
            print(
                f"rep {rep + 1} {task:21s} stock {row['stock'][-1]:6.2f} ms  "
                f"lean {row['lean'][-1]:6.2f} ms  step {row['step'][-1]:.3f} ms | "
                f"load avg {load()}",
                flush=True,
            )

    def summary(values: list[float], digits: int = 2) -> str:
        return (
            f"{statistics.median(values):.{digits}f} "
            f"[{min(values):.{digits}f}-{max(values):.{digits}f}]"
        )

    print("\nmedian [min-max] over the repetitions:")
    print("| task | stock reset, ms | lean reset, ms | stock / lean | one step, ms |")
    print("|---|---|---|---|---|")
    for task, row in table.items():
        ratios = [s / lean for s, lean in zip(row["stock"], row["lean"])]
        print(
            f"| {task} | {summary(row['stock'])} | {summary(row['lean'])} | "
            f"{summary(ratios)} | {summary(row['step'], 3)} |"
        )
    print(f"load avg now: {load()}")


if __name__ == "__main__":
    main()
