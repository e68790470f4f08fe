"""The two halves of an overlapped many-seeds step, each measured on its own and together.

    python benchmarks/bench_overlap_halves.py --seeds 16 --busy 8 --repeats 3

With ``overlap=true`` a step costs the larger of two halves: the worker's (the N envs
and their oracles, in a child process) and this process' (acting, the teacher's
judgement, the updates), plus the hand-over. For N seeds of the config's task this
times, side by side in each repetition, ms per step of the N envs:

* ``bare``: the N envs with the teacher transform in this process, random actions
  (``bench_seeds.py``'s bare loop);
* ``worker's work here``: what the worker does per step (``serve_command``: step, oracle,
  the writes into shared memory), made in this process: its half without the hand-over;
* ``worker, alone``: :class:`~torchrl_coach.envs.env_worker.EnvWorker`'s round trip
  (send the action, wait for the step) with this process idle meanwhile;
* ``worker, beside products``: the same round trip while this process computes
  ``--busy`` ms of batched products between sending and waiting (a stand-in for the
  updates);
* ``products, alone`` / ``products, beside the worker``: those products' own time
  with the worker idle and with it stepping: what the other process costs this one.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import torch
from bench_seeds import bare, config, load

from torchrl_coach.envs.env_worker import EXPERT_ACTION_KEY, EnvWorker, serve_command, slot_views
from torchrl_coach.runs.many_seeds import build_vectorized_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--busy", type=float, default=8.0, help="ms of products per step")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    cfg = config(f"num_seeds={args.seeds}")
    run = build_vectorized_run(cfg)
    spec, oracle = run.env.action_spec, run.teacher.oracle
    # the worker's own code for a command (``env_worker.serve_command``), in this process:
    # its own envs, written into a shared slot
    env = run.env_factory()
    slot = env.fake_tensordict().clone()
    slot.set(EXPERT_ACTION_KEY, torch.zeros_like(slot.get("action")))
    views = slot_views(slot.share_memory_())
    state = {"root": serve_command(env, None, views, oracle, reset=True)}

    def worker_work() -> None:
        views[0].copy_(spec.rand())  # as send_step writes the action into the slot
        state["root"] = serve_command(env, state["root"], views, oracle, reset=False)

    x = torch.randn(args.seeds, 20, 128, requires_grad=True)
    w = torch.randn(args.seeds, 128, 128, requires_grad=True)

    def product() -> None:
        torch.bmm(x, w).tanh().sum().backward()

    for _ in range(3):  # warm-up, then calibrate on 10 calls
        product()
    start = time.perf_counter()
    for _ in range(10):
        product()
    calls = max(1, round(args.busy / 1e3 / ((time.perf_counter() - start) / 10)))

    def products() -> float:
        start = time.perf_counter()
        for _ in range(calls):
            product()
        return time.perf_counter() - start

    worker = EnvWorker(run.env_factory, run.env.base_env.fake_tensordict(), oracle=oracle)
    worker.reset()
    table: dict[str, list[float]] = {}

    def record(name: str, seconds: float) -> None:
        table.setdefault(name, []).append(seconds / args.steps * 1e3)

    print(
        f"N={args.seeds} | {args.steps} steps per phase | {calls} products per step | "
        f"load avg {load()}",
        flush=True,
    )
    for rep in range(args.repeats):
        record("bare", bare(cfg, args.steps)[0])
        start = time.perf_counter()
        for _ in range(args.steps):
            worker_work()
        record("worker's work here", time.perf_counter() - start)
        start = time.perf_counter()
        for _ in range(args.steps):
            worker.send_step(spec.rand())
            worker.recv_step()
        record("worker, alone", time.perf_counter() - start)
        busy, start = 0.0, time.perf_counter()
        for _ in range(args.steps):
            worker.send_step(spec.rand())
            busy += products()
            worker.recv_step()
        record("worker, beside products", time.perf_counter() - start)
        record("products, beside the worker", busy)
        record("products, alone", sum(products() for _ in range(args.steps)))
        line = "  ".join(f"{k} {v[-1]:.2f}" for k, v in table.items())
        print(f"rep {rep + 1} ms/step: {line}  | load avg {load()}", flush=True)
    worker.close()
    env.close()
    run.close()
    print("\nmedian [min-max] over the repetitions, ms per step:")
    for k, v in table.items():
        print(f"  {k:28s} {statistics.median(v):7.2f} [{min(v):.2f}-{max(v):.2f}]")
    ratios = [a / b for a, b in zip(table["worker, alone"], table["worker's work here"])]
    slowed = [a / b for a, b in zip(table["products, beside the worker"], table["products, alone"])]
    print(
        f"hand-over: the worker's round trip / its work here {statistics.median(ratios):.2f} "
        f"[{min(ratios):.2f}-{max(ratios):.2f}]; products beside the worker / alone "
        f"{statistics.median(slowed):.2f} [{min(slowed):.2f}-{max(slowed):.2f}]"
    )


if __name__ == "__main__":
    main()
