"""The time steps of ``N`` stacked runs, each with its updates made, in one process or two.

:class:`VectorizedSteps` is :class:`~torchrl_coach.experiment.TrainingSteps`
for the runs of :func:`~torchrl_coach.vectorized.build_vectorized_run`. Two
drivers make the same steps and updates:

* ``overlap=False``: the ``N`` envs (a TorchRL ``SerialEnv`` with the
  teacher transform) step in this process, then the updater makes the
  updates of the step;
* ``overlap=True``: the ``N`` envs and their oracles step in a child process
  (:class:`~torchrl_coach.overlap.EnvWorker`, the one-run worker: it steps
  whatever env its factory makes, here the same ``SerialEnv``) while this
  process makes the stacked updates of the same step. The argument of
  :mod:`torchrl_coach.overlap` holds run by run: the updates of step ``t``
  read only ``s_t``, ``a_t`` and ``h_t``, the envs' step ``t`` reads only
  ``a_t``. The teacher still judges every step here (its random streams and
  its step count stay in this process, checkpointed with the run); only the
  oracles' actions come from the worker, computed by the same oracle on the
  same states. The result is the same bit for bit (tested through the recipe).

With a free second core the wall time per step is about the larger of the
two halves instead of their sum. On a machine whose cores are all busy it
only adds the exchange (``benchmarks/bench_seeds.py`` times both drivers beside
the bare loop).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from tensordict import TensorDictBase
from torchrl._utils import timeit

from torchrl_coach.overlap import EnvWorker, overlapped_steps
from torchrl_coach.teachers import SimulatedTeacher


class VectorizedSteps:
    """``total_steps`` steps of every run of ``run``; yields ``(transition, info)``.

    ``transition`` holds one row per run (``s_t``, ``a_t``, and at ``"next"``
    the feedback ``h_t`` and what the envs returned); ``info`` is
    :meth:`~torchrl_coach.vectorized.VectorizedCoachUpdater.step`'s answer.
    Each transition is valid until the next one is asked for.

    Args:
        run: a :class:`~torchrl_coach.vectorized.VectorizedRun`.
        total_steps: steps of each run.
        overlap: step the envs and oracles in a child process (see the module).
    """

    def __init__(self, run: Any, total_steps: int, *, overlap: bool = False) -> None:
        self.worker: EnvWorker | None = None
        if overlap:
            if not isinstance(run.teacher, SimulatedTeacher):
                raise ValueError("overlap=true with num_seeds > 1 needs the simulated teacher.")
            self.worker = EnvWorker(
                run.env_factory, run.env.base_env.fake_tensordict(), oracle=run.teacher.oracle
            )
            self._steps = overlapped_steps(
                self.worker, run.updater.policy, run.teacher, run.updater.step, total_steps
            )
        else:
            self._steps = _serial_steps(run, int(total_steps))

    def __iter__(self) -> Iterator[tuple[TensorDictBase, dict[str, Any]]]:
        return iter(self._steps)

    def shutdown(self) -> None:
        self._steps.close()
        if self.worker is not None:
            self.worker.close()


def _serial_steps(run: Any, total_steps: int) -> Iterator[tuple[TensorDictBase, dict[str, Any]]]:
    updater, env = run.updater, run.env
    td = env.reset()
    for _ in range(total_steps):
        # Run r's policy acts in env r; then each env steps (and, where its episode
        # ended, resets on its own) and the teacher judges the step.
        with timeit("vec/act"):
            td = updater.policy(td)
        with timeit("vec/env"):
            data, td = env.step_and_maybe_reset(td)
        with timeit("vec/update"):
            info = updater.step(data)
        yield data, info
