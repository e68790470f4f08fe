"""Environment steps per second of the KUKA tasks, driven by their oracles.

Prints, per task: TorchRL env steps/s with the oracle in the loop (what a training run
sees), the same without TorchRL (the simulation, the controller and the oracle alone), and
the raw MuJoCo physics rate (``mj_step`` calls/s and what that means in control steps/s).

    python benchmarks/bench_kuka_env.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
import torch

from torchrl_coach.envs.kuka import make_kuka_env, make_kuka_oracle
from torchrl_coach.envs.kuka.env import N_SUBSTEPS


def bench_task(task: str, steps: int) -> dict[str, float]:
    """Steps per second of ``task``, three ways (see the module docstring)."""
    env = make_kuka_env(task, seed=0)
    oracle = make_kuka_oracle(task)

    td = env.reset()
    episodes, successes = 0, 0
    start = time.perf_counter()
    for _ in range(steps):
        td["action"] = oracle.action(td)
        td = env.step(td)["next"]
        if td["done"]:
            episodes += 1
            successes += bool(td["success"])
            td = env.reset()
    env_rate = steps / (time.perf_counter() - start)

    # The same loop without TorchRL's tensordict plumbing.
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        state = env._state()
        a = oracle.action_from_state(state)
        env.data.ctrl[:] = env.controller.solve(env._command(a))
        mujoco.mj_step(env.model, env.data, nstep=N_SUBSTEPS)
    bare_rate = steps / (time.perf_counter() - start)

    env.reset()
    n = steps * N_SUBSTEPS
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(env.model, env.data, nstep=N_SUBSTEPS)
    physics_rate = n / (time.perf_counter() - start)
    return {
        "env_steps_per_s": env_rate,
        "bare_steps_per_s": bare_rate,
        "mj_steps_per_s": physics_rate,
        "physics_limited_env_steps_per_s": physics_rate / N_SUBSTEPS,
        "episodes": episodes,
        "success_rate": successes / max(1, episodes),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    np.random.seed(0)
    print(f"torch threads: {torch.get_num_threads()}, MuJoCo {mujoco.__version__}")
    for task in ("kuka-push-box", "kuka-park-box"):
        r = bench_task(task, args.steps)
        print(
            f"{task}: {r['env_steps_per_s']:7.0f} env steps/s with the oracle (TorchRL), "
            f"{r['bare_steps_per_s']:7.0f} without TorchRL | raw MuJoCo "
            f"{r['mj_steps_per_s']:8.0f} mj_step/s = {r['physics_limited_env_steps_per_s']:6.0f} "
            f"control steps/s ({N_SUBSTEPS} substeps) | {r['episodes']} episodes, "
            f"success {r['success_rate']:.0%}"
        )


if __name__ == "__main__":
    main()
