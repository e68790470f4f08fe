"""The stacked runs in contiguous shards, whose batch updates run in threads side by side.

The ``R`` runs of a many-runs updater never share a parameter, an optimizer slot or a
random stream, so the batch updates of runs ``0 .. R/2 - 1`` and of runs ``R/2 .. R - 1``
can be computed at the same time. A :class:`RunShard` is such a contiguous range of runs:
its parameters are views of the stacked tensors (``net.params[k][first:stop]``, no copy)
and it has the closed-form gradients of its own (their activation and gradient buffers
are per shard, so two threads never write the same scratch tensor). Each run's arithmetic
is the same in a shard as in the whole stack (a batched product computes each run's
matrix on its own, the fused Adam steps each run's slices on their own), so the training
is the same bit for bit whatever the number of shards (``tests/test_run_shards.py``).

Torch's kernels release the GIL, so the shards' products run on as many cores as there are
threads. Torch's own intra-op threads, which split each product instead of the runs, were
slower than one beside the env worker (``benchmarks/bench_overlap_floor.py --threads 2``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch

from torchrl_coach.modules.stacked import StackedMLP
from torchrl_coach.trainers.mlp_gradients import StackedTanhMLPGradients


class RunShard:
    """Runs ``first .. stop - 1`` of stacked networks: views of their parameters and the
    closed-form gradients of this shard (made on first use, per network)."""

    def __init__(self, first: int, stop: int, closed_form: bool = True) -> None:
        if not 0 <= first < stop:
            raise ValueError(f"a shard holds runs first .. stop - 1, got {first} .. {stop - 1}.")
        self.first, self.stop = first, stop
        self.closed_form = closed_form
        self._params: dict[int, list[torch.Tensor]] = {}
        self._closed_forms: dict[int, StackedTanhMLPGradients | None] = {}

    @property
    def size(self) -> int:
        return self.stop - self.first

    def params(self, net: StackedMLP) -> list[torch.Tensor]:
        """``net``'s parameters of this shard's runs (views: updates land in ``net``)."""
        views = self._params.get(id(net))
        if views is None:
            views = self._params[id(net)] = [
                p if self.size == p.shape[0] else p[self.first : self.stop] for p in net.params
            ]
        return views

    def gradients(self, net: StackedMLP) -> StackedTanhMLPGradients | None:
        """This shard's closed form for ``net`` (``None``: not a tanh MLP, or switched off)."""
        if id(net) not in self._closed_forms:
            self._closed_forms[id(net)] = (
                StackedTanhMLPGradients.of(net) if self.closed_form else None
            )
        return self._closed_forms[id(net)]

    def local(self, runs: torch.Tensor) -> torch.Tensor:
        """Run indices as rows of this shard's tensors."""
        return runs if self.first == 0 else runs - self.first

    def holds(self, runs: torch.Tensor) -> torch.Tensor:
        """Which of ``runs`` are this shard's (a bool mask)."""
        return (runs >= self.first) & (runs < self.stop)


def split_runs(num_runs: int, shards: int, closed_form: bool = True) -> list[RunShard]:
    """``shards`` contiguous shards of ``num_runs`` runs, as equal as they come (at most
    one per run)."""
    if shards < 1:
        raise ValueError(f"shards must be >= 1, got {shards}.")
    bounds = torch.arange(num_runs).tensor_split(min(shards, num_runs))
    return [RunShard(int(b[0]), int(b[-1]) + 1, closed_form) for b in bounds]


class ShardThreads:
    """Calls a function once per job, the first job in this thread, the others in a pool
    of ``threads - 1`` threads (each with this thread's count of torch threads), and
    returns when all are done; an exception of any job is raised here.

    Written on :class:`concurrent.futures.ThreadPoolExecutor`; its threads start at the
    first call with more than one job, so that a child process forked before that (the
    env or evaluation worker) is forked from a one-thread process.
    """

    def __init__(self, threads: int) -> None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}.")
        self.threads = threads
        self._pool: ThreadPoolExecutor | None = None

    def map(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> None:
        if len(jobs) > self.threads:
            raise ValueError(f"{len(jobs)} jobs for {self.threads} threads.")
        if len(jobs) == 1:
            fn(*jobs[0])
            return
        if self._pool is None:
            torch_threads = torch.get_num_threads()
            self._pool = ThreadPoolExecutor(
                self.threads - 1,
                thread_name_prefix="run-shard",
                # OpenMP's thread count is per thread: a new thread would take the default
                initializer=torch.set_num_threads,
                initargs=(torch_threads,),
            )
        futures = [self._pool.submit(fn, *job) for job in jobs[1:]]
        try:
            fn(*jobs[0])
        finally:
            for future in futures:  # every job ends before this call does, failed or not
                future.exception()
        for future in futures:
            future.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
