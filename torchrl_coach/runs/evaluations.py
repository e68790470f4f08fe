"""A run's evaluations, made in a child process while the training goes on.

An evaluation of the policy of step ``t`` reads that policy and the eval env, and the
training reads neither: the policy is copied at ``t`` and the eval env is the
evaluation's alone. So the evaluation can run beside the training's steps after ``t``,
on a core the training leaves idle (the env worker of ``overlap=true`` waits for the
updates most of each step; without overlap the second core is idle). Its results are
those of :func:`~torchrl_coach.runs.experiment.evaluate` in the training's process, bit
for bit (``tests/test_evaluations.py``); only when they are logged changes.

:class:`Evaluations` keeps the run's log rows in step order all the same: a row logged
while an evaluation is out waits for it (W&B takes a run's steps in order only), and the
checkpoint of step ``t`` is written once the evaluation row of ``t`` is logged. A run
killed while an evaluation is out thus resumes from the checkpoint before, whose row is
logged, and makes those steps again; a run stopped by Ctrl-C or SIGTERM waits for its
evaluations before it saves its state.
"""

from __future__ import annotations

import copy
import io
import json
import math
import os
import signal
import traceback
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.multiprocessing as mp
from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from torchrl_coach.envs.env_worker import stop_child, worker_start_method
from torchrl_coach.runs.checkpoint import write_atomically
from torchrl_coach.runs.experiment import evaluate
from torchrl_coach.runs.tracking import log_metrics

_EVALUATE, _CLOSE = b"e", b"c"
_OK, _ERROR = b"k", b"e"
#: the child's niceness: it takes what the training's processes leave of the cores
NICENESS = 10


def _serve(conn, env_factory: Callable[[], EnvBase], policy: TensorDictModule, episodes: int):
    """The child process: evaluates each policy state it is sent, in order."""
    torch.set_num_threads(1)
    # as the env worker's child: SIGTERM ends it, Ctrl-C is the parent's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.nice(NICENESS)
    try:
        env = env_factory()
    except Exception:
        conn.send_bytes(_ERROR + traceback.format_exc().encode())
        return
    conn.send_bytes(_OK)
    while True:
        try:
            message = conn.recv_bytes()
        except EOFError:  # the training's process is gone
            message = _CLOSE
        if message[:1] == _CLOSE:
            env.close()
            return
        try:
            state = torch.load(io.BytesIO(message[1:]), weights_only=True)
            policy.load_state_dict(state)
            result = evaluate(policy, env, episodes)
        except Exception:
            conn.send_bytes(_ERROR + traceback.format_exc().encode())
            continue
        conn.send_bytes(_OK + json.dumps(result).encode())


class EvaluationWorker:
    """:func:`~torchrl_coach.runs.experiment.evaluate` in a child process.

    The child makes its own eval env with ``env_factory`` (seeded as the run's eval
    env, so it runs the episodes that env would) and keeps a copy of ``policy``;
    :meth:`submit` sends the policy's parameters (a state dict, a few hundred kB) and
    returns at once, :meth:`result` waits for the oldest evaluation not yet returned.

    Args:
        env_factory: makes the eval env in the child; picklable where it is spawned.
        policy: the run's policy module (its architecture; the parameters are sent
            with each evaluation).
        episodes: episodes per evaluation.
        start_method: ``"fork"``, ``"spawn"`` or ``None`` (fork where it is safe, as
            :class:`~torchrl_coach.envs.env_worker.EnvWorker`).
        timeout: seconds to wait for the child to make its env.

    Raises:
        RuntimeError: the child died, failed to make its env or to evaluate.
    """

    def __init__(
        self,
        env_factory: Callable[[], EnvBase],
        policy: TensorDictModule,
        episodes: int,
        *,
        start_method: str | None = None,
        timeout: float = 120.0,
    ) -> None:
        ctx = mp.get_context(start_method or worker_start_method())
        self._conn, child = ctx.Pipe()
        # A copy: a spawned child receives a module's tensors in shared memory, which would
        # otherwise be the training's own parameters, changing while it evaluates.
        self.process = ctx.Process(
            target=_serve, args=(child, env_factory, copy.deepcopy(policy), episodes), daemon=True
        )
        self.process.start()
        child.close()
        self.pending = 0
        self._closed = False
        try:
            self._answer(timeout, "making its eval env")
        except RuntimeError:
            self.close()
            raise

    def submit(self, policy: TensorDictModule) -> None:
        """Starts an evaluation of ``policy``'s parameters as they are now."""
        buffer = io.BytesIO()
        torch.save(policy.state_dict(), buffer)
        try:
            self._conn.send_bytes(_EVALUATE + buffer.getvalue())
        except (BrokenPipeError, ConnectionResetError):
            raise RuntimeError(self._died("before an evaluation")) from None
        self.pending += 1

    def ready(self) -> bool:
        """Whether the oldest evaluation out has its result."""
        return self.pending > 0 and self._conn.poll(0)

    def result(self) -> dict[str, float]:
        """The oldest evaluation's result (waits for it)."""
        if self.pending == 0:
            raise RuntimeError("no evaluation was submitted.")
        answer = self._answer(None, "evaluating")
        self.pending -= 1
        return json.loads(answer)

    def _answer(self, timeout: float | None, what: str) -> bytes:
        waited = 0.0
        while not self._conn.poll(1.0):  # in slices: a dead child never answers
            waited += 1.0
            if not self.process.is_alive():
                raise RuntimeError(self._died(f"while {what}"))
            if timeout is not None and waited >= timeout:
                raise RuntimeError(f"the evaluation worker did not answer within {timeout} s.")
        try:
            answer = self._conn.recv_bytes()
        except EOFError:
            raise RuntimeError(self._died(f"while {what}")) from None
        if answer[:1] == _ERROR:
            raise RuntimeError(f"the evaluation worker failed {what}:\n{answer[1:].decode()}")
        return answer[1:]

    def _died(self, when: str) -> str:
        self._closed = True
        return (
            f"the evaluation worker (pid {self.process.pid}) died {when} "
            f"(exit code {self.process.exitcode})."
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        stop_child(self.process, self._conn, _CLOSE, answered=False)

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


@dataclass
class _Row:
    step: int
    metrics: dict[str, float]


@dataclass
class _Evaluation:
    step: int
    row: dict[str, float]  # the row's other columns, taken at the evaluation's step
    checkpoint: bytes | None


class Evaluations:
    """The evaluations of a run and its log rows, logged in step order.

    :meth:`evaluate` evaluates the policy now (``worker=None``) or hands it to an
    :class:`EvaluationWorker`; its row (``row`` plus the results under ``eval/``) is
    logged when the results are in, then its checkpoint (``checkpoint``, bytes of the
    run's state at that step) is written to ``checkpoint_path``. :meth:`log` logs a row at
    once, or after the evaluations still out. Call :meth:`poll` once per step and
    :meth:`finish` before the run's state is saved or the run ends.

    Args:
        loggers: the run's loggers.
        policy, env, episodes: what is evaluated and how (``env`` is used only without
            a worker).
        worker: an :class:`EvaluationWorker` for evaluations beside the training, or
            ``None``.
        checkpoint_path: where each evaluation's checkpoint is written.
    """

    def __init__(
        self,
        loggers: list[Logger],
        policy: TensorDictModule,
        env: EnvBase,
        episodes: int,
        *,
        worker: EvaluationWorker | None = None,
        checkpoint_path: str | Path | None = None,
    ) -> None:
        self.loggers, self.policy, self.env, self.episodes = loggers, policy, env, episodes
        self.worker = worker
        self.checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
        #: the results of the last evaluation logged
        self.last: dict[str, float] = {"success_rate": math.nan}
        self._queue: deque[_Row | _Evaluation] = deque()

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        """Logs ``metrics`` at ``step``, after the rows of the evaluations still out."""
        if self._queue:
            self._queue.append(_Row(step, dict(metrics)))
        else:
            log_metrics(self.loggers, dict(metrics), step)

    def evaluate(
        self, step: int, row: Mapping[str, float], checkpoint: bytes | None = None
    ) -> None:
        """Evaluates the policy as it is now; see the class."""
        evaluation = _Evaluation(step, dict(row), checkpoint)
        if self.worker is None:
            self._log(evaluation, evaluate(self.policy, self.env, self.episodes))
            return
        self.worker.submit(self.policy)
        self._queue.append(evaluation)

    def poll(self, wait: bool = False) -> None:
        """Logs the evaluations whose results are in, and the rows after them."""
        while self._queue:
            entry = self._queue[0]
            if isinstance(entry, _Row):
                log_metrics(self.loggers, entry.metrics, entry.step)
            elif wait or self.worker.ready():
                self._log(entry, self.worker.result())
            else:
                return
            self._queue.popleft()

    def finish(self) -> dict[str, float]:
        """Waits for every evaluation out and logs it; returns the last results."""
        self.poll(wait=True)
        return self.last

    def close(self) -> None:
        """:meth:`finish`, then ends the worker (also when finishing fails)."""
        try:
            self.finish()
        finally:
            if self.worker is not None:
                self.worker.close()

    def _log(self, evaluation: _Evaluation, results: dict[str, Any]) -> None:
        self.last = results
        row = {**evaluation.row, **{f"eval/{k}": float(v) for k, v in results.items()}}
        log_metrics(self.loggers, row, evaluation.step)
        if evaluation.checkpoint is not None and self.checkpoint_path is not None:
            write_atomically(self.checkpoint_path, evaluation.checkpoint)
