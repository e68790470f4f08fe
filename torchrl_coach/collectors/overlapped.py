"""OverlappedCollector: TorchRL's one-step collector, with the env stepping beside the updates.

A training of Algorithms 3 and 4 collects one step per batch (the policy acting at
``t`` must have absorbed the updates of every step before ``t``), so with TorchRL's
:class:`~torchrl.collectors.Collector` the env's step and the step's updates take turns
on one core. The updates of step ``t`` read only ``s_t``, ``a_t`` and ``h_t``, the
env's step ``t`` only ``a_t`` (see :mod:`torchrl_coach.envs.env_worker`): this
collector starts the env's step in a child process, hands ``(s_t, a_t, h_t)`` to
``on_step`` (the updater) while the env runs, and then yields the whole transition, as
``Collector(frames_per_batch=1)`` yields it (without its time dimension of length 1). A
loop that treats a step as a step runs on either, and both make the same updates, bit for
bit.

The one thing a plain collector does not have is ``on_step``: the updates must happen
between the env's start and its end, so the collector calls them, and keeps their answer
for the batch it yields in :attr:`OverlappedCollector.last_update`.

With ``in_process=True`` the env steps in this process instead
(:class:`~torchrl_coach.envs.env_worker.LocalEnvStepper`), after the step's updates: the
same loop and the same batches on one core, without the per-step work that TorchRL's
``Collector`` does for a batch of one step (what ``recipes/train.py`` runs by default).
With ``local_env_fn``, the envs of the last rows step in this process after the updates
and the others in the child, side by side
(:class:`~torchrl_coach.envs.env_split.SplitEnvStepper`): the same batches again.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.collectors import BaseCollector
from torchrl.envs import EnvBase

from torchrl_coach.envs.env_split import SplitEnvStepper
from torchrl_coach.envs.env_worker import EnvWorker, LocalEnvStepper, overlapped_steps
from torchrl_coach.teachers.simulated import Oracle, Teacher


class OverlappedCollector(BaseCollector):
    """One step per batch, the env in a child process while ``on_step`` runs here.

    Each batch is the step's tensordict: ``s_t``, ``a_t``, and at ``"next"`` the
    teacher's feedback ``h_t`` and what the env returned (after a reset, the next
    episode's first state is the following batch's root), as TorchRL's
    ``Collector(frames_per_batch=1, return_same_td=True, track_traj_ids=False)`` yields
    it over a :class:`~torchrl_coach.TeacherTransform`-ed env, entry for entry, without
    the collector's time dimension of length 1: a batch has the env's batch size (``()``
    for one env, ``(N,)`` for ``N`` envs stepped together). A batch's tensors are valid
    until the batch after next is asked for: clone what must be kept longer.

    The policy acts in this process, so the updates ``on_step`` makes to its weights act
    at the next step with no weight synchronisation.

    Args:
        create_env_fn: makes the env (without the teacher transform) in the child;
            picklable where the child is spawned (see :class:`EnvWorker`).
        policy: acts on ``s_t`` (a :class:`~tensordict.nn.TensorDictModule` writing
            ``"action"``).
        teacher: judges ``(s_t, a_t)`` in this process; its feedback goes to
            ``("next", feedback_key)``.

    Keyword Args:
        total_frames: steps to collect (one per batch).
        on_step: called with each step's ``(s_t, a_t, h_t)`` while the env makes the
            step; its answer is :attr:`last_update` when the batch is yielded.
        template: the layout of one step of the env (``env.fake_tensordict()``).
        oracle: a stateless oracle whose actions the worker computes beside the env,
            for a :class:`~torchrl_coach.SimulatedTeacher` to read (``None``: the
            teacher asks its own oracle here).
        feedback_key: where ``h_t`` goes under ``"next"``.
        start_method: how the child starts (see :class:`EnvWorker`).
        in_process: the env made and stepped in this process, after each step's updates
            (no child, no second core needed); the same batches.
        local_env_fn: makes the envs of the template's last rows (a batched env of ``k``
            envs), stepped in this process after each step's updates while the child
            steps ``create_env_fn``'s, those of the first rows; the same batches.

    Examples:
        >>> from torchrl_coach import SimulatedTeacher, make_policy
        >>> from torchrl_coach.collectors import OverlappedCollector
        >>> from torchrl_coach.envs import make_env, make_oracle
        >>> teacher = SimulatedTeacher(make_oracle("plate-slide"), seed=0)
        >>> factory = lambda: make_env("plate-slide", seed=0)
        >>> collector = OverlappedCollector(
        ...     factory, make_policy(6, 4), teacher, total_frames=3,
        ...     on_step=lambda td: td.get(("next", "feedback")).abs().sum().item(),
        ...     template=factory().fake_tensordict())
        >>> for batch in collector:
        ...     assert batch.batch_size == () and ("next", "observation") in batch.keys(True)
        >>> len(collector), collector.last_update >= 0
        (3, True)
        >>> collector.shutdown()
    """

    def __init__(
        self,
        create_env_fn: Callable[[], EnvBase],
        policy: TensorDictModule,
        teacher: Teacher,
        *,
        total_frames: int,
        on_step: Callable[[TensorDictBase], Any],
        template: TensorDictBase,
        oracle: Oracle | None = None,
        feedback_key: str = "feedback",
        start_method: str | None = None,
        in_process: bool = False,
        local_env_fn: Callable[[], EnvBase] | None = None,
    ) -> None:
        super().__init__()
        if int(total_frames) < 0:
            raise ValueError(f"total_frames must be >= 0, got {total_frames}.")
        self.total_frames = int(total_frames)
        self.frames_per_batch = self.requested_frames_per_batch = 1
        self.policy, self.teacher, self.on_step = policy, teacher, on_step
        self.feedback_key = feedback_key
        self.worker: EnvWorker | LocalEnvStepper | SplitEnvStepper
        if in_process:
            self.worker = LocalEnvStepper(create_env_fn(), template, oracle=oracle)
        elif local_env_fn is not None:
            local_env = local_env_fn()
            rows = template.batch_size[0] - local_env.batch_size[0]
            local = LocalEnvStepper(local_env, template[rows:], oracle=oracle)
            try:
                worker = EnvWorker(
                    create_env_fn, template[:rows], oracle=oracle, start_method=start_method
                )
            except BaseException:
                local.close()
                raise
            self.worker = SplitEnvStepper(worker, local)
        else:
            self.worker = EnvWorker(
                create_env_fn, template, oracle=oracle, start_method=start_method
            )
        self._steps: Iterator | None = None
        self._frames = 0
        #: ``on_step``'s answer for the batch yielded last.
        self.last_update: Any = None

    def iterator(self) -> Iterator[TensorDictBase]:
        if self._steps is not None:
            raise RuntimeError("an OverlappedCollector is iterated once (its env is mid-run).")
        self._steps = overlapped_steps(
            self.worker,
            self.policy,
            self.teacher,
            self.on_step,
            self.total_frames - self._frames,
            feedback_key=self.feedback_key,
        )
        key, previous = self.feedback_key, None
        for batch, update in self._steps:
            self._frames += 1
            self.last_update = update
            # A TeacherTransform-ed env also carries h at the root, as it does every
            # observation: the previous step's, zero after a reset. Nothing here reads it;
            # it keeps the batches those of Collector, key for key.
            h = batch.get(("next", key))
            batch.set(key, torch.zeros_like(h) if previous is None else previous)
            done = batch.get(("next", "done"))
            previous = h if not done.any() else torch.where(done, torch.zeros_like(h), h)
            yield batch

    def shutdown(self, timeout: float | None = None, close_env: bool = True, **kwargs) -> None:
        # closing the steps first gives the teacher back its own oracle
        if self._steps is not None:
            self._steps.close()
        if close_env:
            self.worker.close()

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        raise NotImplementedError(
            "the env lives in the worker, made by create_env_fn: seed it there "
            "(e.g. make_env(task, seed=...))."
        )

    def state_dict(self) -> OrderedDict:
        return OrderedDict(frames=self._frames)

    def load_state_dict(self, state_dict: OrderedDict) -> None:
        self._frames = int(state_dict["frames"])

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(frames={self._frames}/{self.total_frames}, "
            f"teacher={type(self.teacher).__name__}, worker={self.worker.start_method})"
        )
