"""What it costs to step the env in another process, as ``overlap=true`` does.

In one run, on plate-slide with a fixed action, milliseconds per step of:

1. the env itself (``step_and_maybe_reset`` in this process);
2. :class:`~torchrl_coach.envs.env_worker.EnvWorker`: send the action, wait for the step;
3. TorchRL's ``AsyncEnvPool`` with one env (multiprocessing backend,
   shared-memory exchange): ``async_step_and_maybe_reset_send`` then ``_recv``.

A round trip above (1) is the exchange's cost; where it exceeds (1) twice over,
overlapping the step with the updates cannot pay for itself.

Then the seconds from ``EnvWorker(...)`` to its first reset, with the child forked (the
default where :func:`~torchrl_coach.envs.env_worker.worker_start_method` finds it safe)
and spawned (a fresh interpreter importing torch, TorchRL and Meta-World), ``--starts``
times each, alternating: every ``overlap=true`` run pays this once before its first step.

    python benchmarks/bench_env_worker.py --steps 2000
"""

from __future__ import annotations

import argparse
import statistics
import time
from functools import partial

import torch
from torchrl.envs import AsyncEnvPool

from torchrl_coach.envs import make_env
from torchrl_coach.envs.env_worker import EnvWorker


def per_step(step, steps: int) -> float:
    step()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return 1e3 * (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--starts", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    factory = partial(make_env, "plate-slide", seed=0, observation="relative")
    action = torch.zeros(4)

    env = factory()
    state = {"td": env.reset()}

    def direct() -> None:
        state["td"]["action"] = action
        _, state["td"] = env.step_and_maybe_reset(state["td"])

    with EnvWorker(factory, env.fake_tensordict()) as worker:
        worker.reset()

        def worker_step() -> None:
            worker.send_step(action)
            worker.recv_step()

        worker_ms = per_step(worker_step, args.steps)

    pool = AsyncEnvPool([factory], backend="multiprocessing", exchange="shm")
    pool_state = {"td": pool.reset()}

    def pool_step() -> None:
        pool_state["td"]["action"] = action[None]
        pool.async_step_and_maybe_reset_send(pool_state["td"])
        _, pool_state["td"] = pool.async_step_and_maybe_reset_recv()

    pool_ms = per_step(pool_step, args.steps)
    pool.shutdown()
    direct_ms = per_step(direct, args.steps)
    print(f"{args.steps} steps of plate-slide, zero action")
    print(f"(1) env in this process          : {direct_ms:.3f} ms/step")
    print(
        f"(2) EnvWorker round trip         : {worker_ms:.3f} ms/step ({worker_ms / direct_ms:.2f}x)"
    )
    print(f"(3) AsyncEnvPool (shm) round trip: {pool_ms:.3f} ms/step ({pool_ms / direct_ms:.2f}x)")

    starts: dict[str, list[float]] = {"fork": [], "spawn": []}
    for _ in range(args.starts):
        for method, times in starts.items():
            start = time.perf_counter()
            with EnvWorker(factory, env.fake_tensordict(), start_method=method) as worker:
                worker.reset()
                times.append(time.perf_counter() - start)
    for method, times in starts.items():
        print(
            f"start to first reset, {method:5s}: median {statistics.median(times):.2f} s "
            f"[{min(times):.2f}-{max(times):.2f}] over {len(times)}"
        )
    ratio = statistics.median(starts["spawn"]) / statistics.median(starts["fork"])
    print(f"spawn / fork: {ratio:.1f}x")


if __name__ == "__main__":
    main()
