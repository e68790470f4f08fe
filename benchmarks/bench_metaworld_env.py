"""Meta-World's own reset and step against MetaWorldEnv's, which skip work they discard.

    python benchmarks/bench_metaworld_env.py --resets 100 --steps 3000 --repeats 5

:class:`~torchrl_coach.envs.metaworld.MetaWorldEnv` replaces three of Meta-World's methods
on its env (:mod:`torchrl_coach.envs.metaworld_lean`), with the same states bit for bit
(``tests/test_metaworld.py``):

* :class:`~torchrl_coach.envs.metaworld_lean.LeanReset`: ``SawyerXYZEnv.reset`` runs the
  task's ``reset_model()`` twice, the first time before ``mj_resetData`` wipes what that
  call simulated; the first call's hand reset (50 x 5 physics substeps) is skipped;
* :func:`~torchrl_coach.envs.metaworld_lean.install_observation_assembly`: the
  observation's hand and object values written into one array, without Meta-World's
  splits and stacks;
* :func:`~torchrl_coach.envs.metaworld_lean.install_puck_quaternion` (plate-slide only):
  the state's puck quaternion without scipy's validity checks where they must pass.

In each repetition, for each task, on one env (seed 0) and in alternating turns so that the
machine's drift touches both alike: Meta-World's reset against the lean one, each after
0-99 random steps (not timed); then ``--steps`` random steps in turns of 250 with
Meta-World's ``_get_curr_obs_combined_no_goal`` and ``_get_quat_objects`` against this
package's.
Prints ms per reset and per step, median [min-max] over the repetitions, and the ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings
from collections.abc import Callable

import numpy as np

from torchrl_coach.envs.metaworld import METAWORLD_TASKS, MetaWorldEnv

#: the methods of a step that torchrl_coach.envs.metaworld_lean replaces
STEP_METHODS = ("_get_curr_obs_combined_no_goal", "_get_quat_objects")


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def random_steps(env: MetaWorldEnv, n: int, rng: np.random.Generator) -> float:
    """Seconds of ``n`` random steps (resetting where an episode ends)."""
    spent = 0.0
    for action in rng.uniform(-1, 1, (n, 4)):
        begin = time.perf_counter()
        _, _, success, truncated = env.raw_step(action)
        spent += time.perf_counter() - begin
        if success or truncated:
            env.raw_reset()
    return spent


def reset_turns(env: MetaWorldEnv, resets: int, rng: np.random.Generator) -> dict[str, float]:
    """ms per reset, Meta-World's and the lean one, ``resets`` of each."""
    mw = env._env
    kinds: dict[str, Callable[[], object]] = {"stock": lambda: type(mw).reset(mw), "lean": mw.reset}
    spent = dict.fromkeys(kinds, 0.0)
    env.raw_reset()
    for _ in range(resets):
        for name, reset in kinds.items():
            random_steps(env, int(rng.integers(0, 100)), rng)
            begin = time.perf_counter()
            reset()
            env._t = 0  # as raw_reset does
            spent[name] += time.perf_counter() - begin
    return {name: 1e3 * t / resets for name, t in spent.items()}


def step_turns(env: MetaWorldEnv, steps: int, rng: np.random.Generator) -> dict[str, float]:
    """ms per step with Meta-World's methods and with this package's in their place."""
    mw = env._env
    own = {name: mw.__dict__[name] for name in STEP_METHODS if name in mw.__dict__}
    spent = {"stock": 0.0, "lean": 0.0}
    env.raw_reset()
    for start in range(0, steps, 250):
        n = min(250, steps - start)
        for name in spent:
            if name == "stock":
                for method in own:
                    delattr(mw, method)  # the class' method
            spent[name] += random_steps(env, n, rng)
            if name == "stock":
                for method, function in own.items():
                    setattr(mw, method, function)
    return {name: 1e3 * t / steps for name, t in spent.items()}


def spread(values: list[float], digits: int = 2) -> str:
    return (
        f"{statistics.median(values):.{digits}f} "
        f"[{min(values):.{digits}f}-{max(values):.{digits}f}]"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--resets", type=int, default=100, help="resets of each kind per repetition"
    )
    parser.add_argument("--steps", type=int, default=3000, help="steps of each kind per repetition")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    rng = np.random.default_rng(0)
    envs = {task: MetaWorldEnv(task, seed=0) for task in METAWORLD_TASKS}
    print(
        f"resets per kind and repetition: {args.resets} | steps: {args.steps} | load avg: {load()}",
        flush=True,
    )
    table: dict[str, dict[str, list[float]]] = {t: {} for t in envs}
    for rep in range(args.repeats):
        for task, env in envs.items():
            row = table[task]
            resets = reset_turns(env, args.resets, rng)
            steps = step_turns(env, args.steps, rng)
            for kind in ("stock", "lean"):
                row.setdefault(f"reset {kind}", []).append(resets[kind])
                row.setdefault(f"step {kind}", []).append(steps[kind])
            print(
                f"rep {rep + 1} {task:21s} reset: stock {resets['stock']:6.2f} ms  lean "
                f"{resets['lean']:6.2f} ms | step: stock {steps['stock']:.3f} ms  lean "
                f"{steps['lean']:.3f} ms | load avg {load()}",
                flush=True,
            )

    print("\nmedian [min-max] over the repetitions, ms:")
    print(
        "| task | Meta-World's reset | lean reset | ratio | Meta-World's step | step here | ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    for task, row in table.items():
        cells = []
        for what, digits in (("reset", 2), ("step", 3)):
            stock, lean = row[f"{what} stock"], row[f"{what} lean"]
            ratios = [s / x for s, x in zip(stock, lean)]
            cells += [spread(stock, digits), spread(lean, digits), spread(ratios)]
        print(f"| {task} | " + " | ".join(cells) + " |")
    print(f"load avg now: {load()}")


if __name__ == "__main__":
    main()
