"""Many envs split between the env worker and this process, stepped side by side.

With ``overlap=true`` and ``N`` seeds, the env worker steps the ``N`` envs while this
process makes the updates of the same step; where the updates are the shorter half
(D-COACH), this process then waits for the worker. :class:`SplitEnvStepper` moves the
last ``k`` envs here: the worker steps the first ``N - k``, this process makes the
step's updates and then steps its ``k`` envs, and the step ends when both are done.
Every env is stepped by the same code on the same actions whichever process holds it,
so the states, the oracle's actions and the training are the same bit for bit
(``tests/test_vectorized_steps.py``); only where the time goes changes. It pays where
the two processes' cores do not slow each other down: on the project's 2-core machine,
where two busy cores do 1.66-1.76x one core's work, it made D-COACH's 16 seeds 0.98-1.07x
faster (``benchmarks/bench_overlap_floor.py --method d_coach --set envs_in_process=2
--against envs_in_process=0``), and ``envs_in_process`` defaults to 0.
"""

from __future__ import annotations

import contextlib

import torch
from tensordict import TensorDictBase

from torchrl_coach.envs.env_worker import EnvWorker, LocalEnvStepper


class SplitEnvStepper:
    """:class:`~torchrl_coach.envs.env_worker.EnvWorker`'s interface over the rows of an
    ``EnvWorker`` (the first) and of a ``LocalEnvStepper`` (the last).

    :meth:`send_step` hands the worker its rows of the action and keeps the others;
    :meth:`recv_step` steps this process' envs, then waits for the worker's, and
    returns the two concatenated (new tensors, valid as long as they are kept).

    Args:
        worker: steps the first rows in its child process.
        local: steps the last rows here (made with the same oracle, or none, as
            ``worker``).
    """

    def __init__(self, worker: EnvWorker, local: LocalEnvStepper) -> None:
        if worker.computes_oracle != local.computes_oracle:
            raise ValueError("the worker and this process' envs must both compute the oracle.")
        self.worker, self.local = worker, local
        self.computes_oracle = worker.computes_oracle
        self.start_method = worker.start_method
        self.rows = int(worker.slots[0].batch_size[0])  # the worker's

    def reset(self) -> TensorDictBase:
        """Resets every env; returns their first steps, the worker's rows first."""
        return torch.cat([self.worker.reset(), self.local.reset()], 0)

    def send_step(self, action: torch.Tensor) -> None:
        """Starts the worker's envs' step; keeps this process' rows for :meth:`recv_step`.

        A non-finite action is refused here, before either part moves, as the batched
        env refuses it before any of its envs moves: none has taken the step.
        """
        finite = torch.isfinite(action).all(-1)
        if not bool(finite.all()):
            k = int((~finite).nonzero()[0, 0])
            raise ValueError(
                f"the action of env {k} is not finite ({action[k].tolist()}); the step was "
                "not taken."
            )
        self.worker.send_step(action[: self.rows])
        self.local.send_step(action[self.rows :])

    def recv_step(self) -> tuple[TensorDictBase, TensorDictBase]:
        """Steps this process' envs (while the worker steps its own), then waits for the
        worker: ``(next, root)`` of every env, as ``EnvWorker.recv_step`` answers."""
        try:
            local_next, local_root = self.local.recv_step()
        except BaseException:
            # the worker is mid-step: leave it idle for whoever closes it
            with contextlib.suppress(Exception):
                self.worker.recv_step()
            raise
        worker_next, worker_root = self.worker.recv_step()
        return (
            torch.cat([worker_next, local_next], 0),
            torch.cat([worker_root, local_root], 0),
        )

    def close(self) -> None:
        try:
            self.worker.close()
        finally:
            self.local.close()
