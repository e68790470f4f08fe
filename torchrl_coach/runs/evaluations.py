"""A run's evaluations, made in a child process while the training goes on.

An evaluation of the policy of step ``t`` reads that policy and the eval env, and the
training reads neither: the policy is copied at ``t`` and the eval env is the
evaluation's alone. So the evaluation can run beside the training's steps after ``t``,
on a core the training leaves idle (the env worker of ``overlap=true`` waits for the
updates most of each step; without overlap the second core is idle). Its results are
those of :func:`~torchrl_coach.runs.experiment.evaluate` in the training's process, bit
for bit (``tests/test_evaluations.py``), and so are the many-seeds loop's, whose stacked
policies the child evaluates with
:func:`~torchrl_coach.runs.experiment.evaluate_stacked` on the runs' eval envs; only
when they are logged changes.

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
import os
import signal
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.multiprocessing as mp
from torchrl.envs import EnvBase

from torchrl_coach.envs.env_worker import await_answer, stop_child, worker_start_method
from torchrl_coach.modules.stacked import StackedPolicy
from torchrl_coach.runs.checkpoint import write_atomically
from torchrl_coach.runs.experiment import evaluate

_EVALUATE, _CLOSE = b"e", b"c"
_OK, _ERROR = b"k", b"e"
#: the child's niceness: it takes what the training's processes leave of the cores
NICENESS = 10


def _serve(
    conn,
    env_factory: Callable[[], Any],
    policy: torch.nn.Module,
    episodes: int,
    evaluate_fn: Callable,
) -> None:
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
    parent = os.getppid()
    while True:
        # In slices: a forked child holds a copy of the parent's end of the pipe, so a
        # training process that was killed leaves no end of file to read, only a new parent.
        if not conn.poll(1.0):
            if os.getppid() != parent:
                break
            continue
        try:
            message = conn.recv_bytes()
        except EOFError:  # the training's process is gone
            message = _CLOSE
        if message[:1] == _CLOSE:
            break
        try:
            _load_parameters(policy, torch.load(io.BytesIO(message[1:]), weights_only=True))
            answer = _OK + json.dumps(evaluate_fn(policy, env, episodes)).encode()
        except Exception:
            answer = _ERROR + traceback.format_exc().encode()
        try:
            conn.send_bytes(answer)
        except OSError:  # the training's process is gone (a broken pipe)
            break
    for e in env if isinstance(env, list) else [env]:
        e.close()


def _parameters(policy: torch.nn.Module) -> dict[str, torch.Tensor]:
    """What makes ``policy`` act as it does now: a module's state dict, or a
    :class:`~torchrl_coach.modules.stacked.StackedPolicy`'s stacked parameters (its
    :class:`~torchrl_coach.modules.stacked.StackedMLP` keeps them outside ``nn.Module``)."""
    if isinstance(policy, StackedPolicy):
        return {str(i): p for i, p in enumerate(policy.net.params)}
    return policy.state_dict()


@torch.no_grad()
def _load_parameters(policy: torch.nn.Module, state: dict[str, torch.Tensor]) -> None:
    if isinstance(policy, StackedPolicy):
        if len(state) != len(policy.net.params):
            raise ValueError(f"{len(state)} tensors for {len(policy.net.params)} parameters.")
        for i, p in enumerate(policy.net.params):
            p.copy_(state[str(i)])
    else:
        policy.load_state_dict(state)


def make_all(factories: Sequence[Callable[[], EnvBase]]) -> list[EnvBase]:
    """One env from each factory: the eval envs of stacked runs, made in the child."""
    return [factory() for factory in factories]


class EvaluationWorker:
    """:func:`~torchrl_coach.runs.experiment.evaluate` in a child process.

    The child makes its own eval env with ``env_factory`` (seeded as the run's eval
    env, so it runs the episodes that env would) and keeps a copy of ``policy``;
    :meth:`submit` sends the policy's parameters (a state dict, a few hundred kB) and
    returns at once, :meth:`result` waits for the oldest evaluation not yet returned.

    Args:
        env_factory: makes the eval env in the child (for ``evaluate_stacked``, the list
            of the runs' eval envs: :func:`make_all`); picklable where it is spawned.
        policy: the run's policy module (its architecture; the parameters are sent
            with each evaluation).
        episodes: episodes per evaluation.
        evaluate_fn: :func:`~torchrl_coach.runs.experiment.evaluate` or
            :func:`~torchrl_coach.runs.experiment.evaluate_stacked`; its results must be
            JSON (numbers, lists, dicts).
        start_method: ``"fork"``, ``"spawn"`` or ``None`` (fork where it is safe, as
            :class:`~torchrl_coach.envs.env_worker.EnvWorker`).
        timeout: seconds to wait for the child to make its env.

    Raises:
        RuntimeError: the child died, failed to make its env or to evaluate.
    """

    def __init__(
        self,
        env_factory: Callable[[], Any],
        policy: torch.nn.Module,
        episodes: int,
        *,
        evaluate_fn: Callable = evaluate,
        start_method: str | None = None,
        timeout: float = 120.0,
    ) -> None:
        ctx = mp.get_context(start_method or worker_start_method())
        self._conn, child = ctx.Pipe()
        # A copy: a spawned child receives a module's tensors in shared memory, which would
        # otherwise be the training's own parameters, changing while it evaluates.
        self.process = ctx.Process(
            target=_serve,
            args=(child, env_factory, copy.deepcopy(policy), episodes, evaluate_fn),
            daemon=True,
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

    def submit(self, policy: torch.nn.Module) -> None:
        """Starts an evaluation of ``policy``'s parameters as they are now."""
        buffer = io.BytesIO()
        torch.save(_parameters(policy), buffer)
        try:
            self._conn.send_bytes(_EVALUATE + buffer.getvalue())
        except (BrokenPipeError, ConnectionResetError):
            raise RuntimeError(
                f"the evaluation worker (pid {self.process.pid}) died before an evaluation "
                f"(exit code {self.process.exitcode})."
            ) from None
        self.pending += 1

    def ready(self) -> bool:
        """Whether the oldest evaluation out has its result."""
        return self.pending > 0 and self._conn.poll(0)

    def result(self) -> Any:
        """The oldest evaluation's result (waits for it)."""
        if self.pending == 0:
            raise RuntimeError("no evaluation was submitted.")
        answer = self._answer(None, "evaluating")
        self.pending -= 1
        return json.loads(answer)

    def _answer(self, timeout: float | None, what: str) -> bytes:
        answer = await_answer(self._conn, self.process, "evaluation worker", what, timeout)
        if answer[:1] == _ERROR:
            raise RuntimeError(f"the evaluation worker failed {what}:\n{answer[1:].decode()}")
        return answer[1:]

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
class _Evaluation:
    on_results: Callable[[Any], None]
    checkpoint: bytes | None  # the run's state at the evaluation's step


class Evaluations:
    """The evaluations of a run (or of many stacked runs), logged in step order.

    :meth:`evaluate` evaluates the policy as it is now, here (``worker=None``) or by an
    :class:`EvaluationWorker`; once the results are in, ``on_results(results)`` logs them
    and the evaluation's ``checkpoint`` (bytes of the run's state at its step) is written
    to ``checkpoint_path``. :meth:`later` makes a log call at once, or after the
    evaluations still out. Call :meth:`poll` once per step, and :meth:`finish` before the
    run's state is saved or the run ends.

    Args:
        policy, env, episodes: what is evaluated, on which eval env(s), how many episodes
            (``env`` is used only without a worker).
        evaluate_fn: :func:`~torchrl_coach.runs.experiment.evaluate` or, for stacked
            runs, :func:`~torchrl_coach.runs.experiment.evaluate_stacked` (the worker's
            must be the same).
        worker: an :class:`EvaluationWorker` for evaluations beside the training, or
            ``None``.
        checkpoint_path: where each evaluation's checkpoint is written.
    """

    def __init__(
        self,
        policy: torch.nn.Module,
        env: EnvBase | Sequence[EnvBase] | None,
        episodes: int,
        *,
        evaluate_fn: Callable = evaluate,
        worker: EvaluationWorker | None = None,
        checkpoint_path: str | Path | None = None,
    ) -> None:
        self.policy, self.env, self.episodes = policy, env, episodes
        self.evaluate_fn, self.worker = evaluate_fn, worker
        self.checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
        self._queue: deque[Callable[[], None] | _Evaluation] = deque()

    def later(self, log: Callable[[], None]) -> None:
        """Calls ``log`` now, or after the evaluations still out have been logged."""
        if self._queue:
            self._queue.append(log)
        else:
            log()

    def evaluate(self, on_results: Callable[[Any], None], checkpoint: bytes | None = None) -> None:
        """Evaluates the policy as it is now; see the class."""
        evaluation = _Evaluation(on_results, checkpoint)
        if self.worker is None:
            self._done(evaluation, self.evaluate_fn(self.policy, self.env, self.episodes))
            return
        self.worker.submit(self.policy)
        self._queue.append(evaluation)

    def poll(self, wait: bool = False) -> None:
        """Logs the evaluations whose results are in, and what was logged after them."""
        while self._queue:
            entry = self._queue[0]
            if not isinstance(entry, _Evaluation):
                entry()
            elif wait or self.worker.ready():
                self._done(entry, self.worker.result())
            else:
                return
            self._queue.popleft()

    def finish(self) -> None:
        """Waits for every evaluation out and logs it."""
        self.poll(wait=True)

    def close(self) -> None:
        """:meth:`finish`, then ends the worker (also when finishing fails)."""
        try:
            self.finish()
        finally:
            if self.worker is not None:
                self.worker.close()

    def _done(self, evaluation: _Evaluation, results: Any) -> None:
        evaluation.on_results(results)
        if evaluation.checkpoint is not None and self.checkpoint_path is not None:
            write_atomically(self.checkpoint_path, evaluation.checkpoint)
