"""The many-seeds corrections buffer against TorchRL replay buffers, one step of N runs.

    python benchmarks/bench_stacked_buffer.py --seeds 16 --repeats 5

A many-seeds step appends the corrections of the runs that were corrected and
draws a mini-batch (20) for each run that makes a batch update. Each run keeps
its own first-in-first-out buffer of K corrections, so each has its own write
cursor: runs are corrected at different steps. TorchRL's storages with
``ndim > 1`` share one cursor across the leading dims, so the natural TorchRL
form is one replay buffer per run (what ``ReplayBufferEnsemble`` also holds).
Times, per step of N runs with every run corrected (the first steps of a
training with the thesis' teacher), side by side in each repetition:

* ``stacked``: :class:`~torchrl_coach.data.stacked.StackedCorrectionBuffer`,
  ``(N, K, ...)`` tensors, one indexed write and one gather for all runs;
* ``torchrl``: N :func:`~torchrl_coach.data.buffer.make_correction_buffer`
  (TorchRL ``TensorDictReplayBuffer``, ``LazyTensorStorage``, ``RandomSampler``),
  one ``add`` and one ``sample`` each, stacked into ``(N, 20, ...)`` as the
  stacked updater needs.

Both buffers are first filled with K corrections per run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict

from torchrl_coach.data.buffer import make_correction_buffer
from torchrl_coach.data.stacked import StackedCorrectionBuffer

OBS, ACT = 6, 4


def rows(n: int) -> dict[str, torch.Tensor]:
    return {
        "observation": torch.randn(n, OBS),
        "action": torch.rand(n, ACT) * 2 - 1,
        "feedback": torch.randint(-1, 2, (n, ACT)).float(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--capacity", type=int, default=15000)
    parser.add_argument("--steps", type=int, default=2000, help="timed steps per repetition")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    n, k = args.seeds, args.capacity
    runs = torch.arange(n)

    stacked = StackedCorrectionBuffer(n, k, batch_size=20)
    for _ in range(k // 100):
        block = rows(n * 100)
        for i in range(100):
            stacked.add(runs, {key: v[i * n : (i + 1) * n] for key, v in block.items()})
    buffers = [make_correction_buffer(k, batch_size=20) for _ in range(n)]
    for b in buffers:
        b.extend(TensorDict(rows(k), batch_size=[k]))

    def stacked_step() -> None:
        stacked.add(runs, rows(n))
        stacked.sample(runs)

    def torchrl_step() -> None:
        data = TensorDict(rows(n), batch_size=[n])
        for r, b in enumerate(buffers):
            b.add(data[r])
        torch.stack([b.sample() for b in buffers])

    times: dict[str, list[float]] = {"stacked": [], "torchrl": []}
    for rep in range(args.repeats):
        for name, fn in (("stacked", stacked_step), ("torchrl", torchrl_step)):
            fn()
            start = time.perf_counter()
            for _ in range(args.steps):
                fn()
            times[name].append((time.perf_counter() - start) / args.steps)
        print(
            f"rep {rep + 1}: stacked {times['stacked'][-1] * 1e3:.3f} ms  torchrl "
            f"{times['torchrl'][-1] * 1e3:.3f} ms per step of {n} runs",
            flush=True,
        )
    ratios = [t / s for s, t in zip(times["stacked"], times["torchrl"])]
    print(
        f"\nmedian [min-max] ms per step: stacked {statistics.median(times['stacked']) * 1e3:.3f} "
        f"[{min(times['stacked']) * 1e3:.3f}-{max(times['stacked']) * 1e3:.3f}], torchrl "
        f"{statistics.median(times['torchrl']) * 1e3:.3f} "
        f"[{min(times['torchrl']) * 1e3:.3f}-{max(times['torchrl']) * 1e3:.3f}]; "
        f"torchrl / stacked {statistics.median(ratios):.1f}x [{min(ratios):.1f}-{max(ratios):.1f}]"
    )


if __name__ == "__main__":
    main()
