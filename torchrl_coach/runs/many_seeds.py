"""Many seeds from the training config: the stacked run, its steps, its checkpoint.

The pieces ``recipes/train.py num_seeds=N`` trains with (its loop, logging and
evaluation live in the recipe, ``recipes/_many_seeds.py``):

* :func:`build_vectorized_run`: the ``N`` seeded envs (one batched Meta-World env,
  a TorchRL ``SerialEnv`` or ``ParallelEnv``: :func:`batched_env_factory`) with the
  teacher transform, the stacked networks, buffers
  and :class:`~torchrl_coach.trainers.vectorized.VectorizedCoachUpdater` (HG-DAgger:
  the intervening teacher as the acting policy and
  :class:`~torchrl_coach.trainers.vectorized_hg_dagger.VectorizedHGDAggerUpdater`); run
  ``r`` is the single run of ``seed + r``.
* :class:`VectorizedSteps`: the time steps of the ``N`` runs, each with its
  updates made, in one process or (``overlap=True``) with the envs and their
  oracles in a worker process. For one run,
  :class:`~torchrl_coach.runs.experiment.TrainingSteps` does the same.
* :func:`save_run_models`, :func:`restore_vectorized_state`: per-seed
  ``models.pt`` and the stacked checkpoint.

**Overlap.** With ``overlap=True`` the ``N`` envs and their oracles step in a
child process (:class:`~torchrl_coach.collectors.OverlappedCollector`, the one-run
collector: its worker steps whatever env its factory makes, here the same batched env)
while this process makes the stacked updates of the same step. The argument of
:mod:`torchrl_coach.envs.env_worker` holds run by run: the updates of step
``t`` read only ``s_t``, ``a_t`` and ``h_t``, the envs' step ``t`` reads only
``a_t``. The teacher still judges every step here (its random streams and its
step count stay in this process, checkpointed with the run); only the oracles'
actions come from the worker, computed by the same oracle on the same states.
The result is the same bit for bit (``tests/test_vectorized_steps.py``). With a
free second core a step costs about the larger of the two halves instead of
their sum; on a machine whose cores are all busy it only adds the exchange
(``benchmarks/bench_seeds.py`` times both beside the bare loop).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl._utils import timeit
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv, TransformedEnv

from torchrl_coach.collectors import OverlappedCollector
from torchrl_coach.data.stacked import StackedCorrectionBuffer, sampling_generator
from torchrl_coach.envs import make_env, task_family
from torchrl_coach.envs.metaworld_batch import MetaWorldBatchEnv
from torchrl_coach.envs.transforms.teacher import TeacherTransform
from torchrl_coach.modules.models import make_human_model, make_policy
from torchrl_coach.runs.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from torchrl_coach.runs.experiment import (
    EVAL_SEED_OFFSET,
    base_env_factory,
    env_kwargs,
    make_simulated_teacher,
    run_meta,
    updater_settings,
    validate_config,
)
from torchrl_coach.teachers.noise import recording_oracle
from torchrl_coach.teachers.simulated import SimulatedTeacher
from torchrl_coach.trainers.hg_dagger import EpisodeStartTransform, InterventionPolicy
from torchrl_coach.trainers.updater import check_method
from torchrl_coach.trainers.vectorized import StackedUpdates, VectorizedCoachUpdater
from torchrl_coach.trainers.vectorized_hg_dagger import DATASET_KEYS, VectorizedHGDAggerUpdater


@dataclass
class VectorizedRun:
    """Everything ``R`` training runs are made of; run ``r`` trains with ``seeds[r]``."""

    seeds: list[int]
    env: TransformedEnv
    eval_envs: list[EnvBase]
    teacher: Any
    updater: StackedUpdates
    meta: dict[str, Any]
    #: makes another copy of ``env``'s base env (the N seeded envs); picklable
    env_factory: partial | None = None
    #: what acts in the envs: the updater's policies, or HG-DAgger's intervening teacher
    acting_policy: TensorDictModuleBase | None = None
    #: make another copy of each of ``eval_envs`` (an evaluation worker's); picklable
    eval_env_factories: list[partial] | None = None
    #: ``env_factory`` for some of the seeds: ``env_factory_for(seeds[:k])``
    env_factory_for: Callable[[list[int]], partial] | None = None

    def __post_init__(self) -> None:
        if self.acting_policy is None:
            self.acting_policy = self.updater.policy

    def close(self) -> None:
        """Closes the envs, keeping this process' torch thread count.

        TorchRL's batched envs raise the thread count when they close (they
        hand their workers' threads back); on a small, busy machine two
        threads on batch-20 products run several times slower than one.
        """
        threads = torch.get_num_threads()
        # a batched env starts lazily: with overlap=true this one never started
        self.env.close(raise_if_closed=False)
        torch.set_num_threads(threads)
        self.updater.close()


def run_seeds(cfg: DictConfig) -> list[int]:
    """``seed, seed + 1, ..., seed + num_seeds - 1``."""
    return [int(cfg.seed) + k for k in range(int(cfg.get("num_seeds", 1)))]


def batched_env_factory(cfg: DictConfig, seeds: list[int]) -> partial:
    """A picklable maker of the ``len(seeds)`` seeded envs, as ``cfg.batched_env`` says.

    ``vector`` (the default): a Meta-World task's envs as one
    :class:`~torchrl_coach.envs.metaworld_batch.MetaWorldBatchEnv`, a KUKA task's as a
    ``SerialEnv`` (it has no batched form); ``serial``: TorchRL's ``SerialEnv``;
    ``parallel``: TorchRL's ``ParallelEnv``, one process per env. Every form steps the
    same envs through the same states.
    """
    kind = cfg.get("batched_env", "vector")  # checked by validate_config
    kwargs = env_kwargs(cfg)
    if kind == "vector" and task_family(cfg.env.name) == "metaworld":
        return partial(MetaWorldBatchEnv, str(cfg.env.name), seeds=list(seeds), **kwargs)
    make = [partial(make_env, str(cfg.env.name), seed=s, **kwargs) for s in seeds]
    return partial(ParallelEnv if kind == "parallel" else SerialEnv, len(seeds), make)


def build_vectorized_run(cfg: DictConfig, *, eval_envs: bool = True) -> VectorizedRun:
    """The batched env (with its teacher), stacked networks, buffers and updater.

    ``eval_envs=False`` leaves ``run.eval_envs`` empty, for a run whose evaluation worker
    makes them from ``run.eval_env_factories``: they are not made twice.

    Run ``r`` is the single run of ``recipes/train.py seed=seeds[r]``: its env
    and eval env are seeded the same way, its networks are initialised from
    ``torch.manual_seed(seeds[r])`` as ``build_run`` does, its teacher stream
    is seeded with ``seeds[r]`` and its buffer samples from a generator left
    where the single run's global RNG is when training starts.
    """
    validate_config(cfg)
    seeds = run_seeds(cfg)
    hg_dagger = cfg.method.name == "hg_dagger"
    method = "hg_dagger" if hg_dagger else check_method(cfg.method.name)
    env_factory = batched_env_factory(cfg, seeds)
    base = env_factory()
    teacher = make_simulated_teacher(cfg, seeds)
    # HG-DAgger's teacher judges in the acting policy, before the step: it decides the action
    judge = EpisodeStartTransform(teacher) if hg_dagger else TeacherTransform(teacher)
    env = TransformedEnv(base, judge)
    eval_env_factories = [base_env_factory(cfg, s + EVAL_SEED_OFFSET) for s in seeds]
    evaluated_here = [make() for make in eval_env_factories] if eval_envs else []
    action_spec = env.action_spec_unbatched
    observation_dim = env.observation_spec_unbatched["observation"].shape[-1]
    action_dim = action_spec.shape[-1]

    policies: list[TensorDictModule] = []
    human_models: list[TensorDictModule] = []

    def networks() -> None:  # what the single run draws from the global RNG, in its order
        policies.append(make_policy(observation_dim, action_dim, num_cells=cfg.policy_cells))
        if method == "bd_coach":
            human_models.append(
                make_human_model(observation_dim, action_dim, num_cells=cfg.human_model_cells)
            )

    generators = [sampling_generator(s, networks) for s in seeds]
    acting_policy = None
    if hg_dagger:
        # D keeps every intervention: a capacity of the whole training, as the single run's
        dataset = StackedCorrectionBuffer(
            len(seeds),
            int(cfg.total_steps),
            batch_size=int(cfg.batch_size),
            generators=generators,
            keys=DATASET_KEYS,
        )
        updater = VectorizedHGDAggerUpdater(
            policies=policies,
            dataset=dataset,
            buffer_sampling_rate=int(cfg.buffer_sampling_rate),
            policy_lr=float(cfg.policy_lr),
        )
        acting_policy = InterventionPolicy(
            updater.policy, teacher, recording_oracle(teacher, seeds), action_spec=action_spec
        )
    else:
        buffer = StackedCorrectionBuffer(
            len(seeds), int(cfg.buffer_size), batch_size=int(cfg.batch_size), generators=generators
        )
        updater = VectorizedCoachUpdater(
            method,
            policies=policies,
            human_models=human_models or None,
            buffer=buffer,
            action_spec=action_spec,
            update_threads=int(cfg.get("update_threads", 1)),
            **updater_settings(cfg),
        )
    return VectorizedRun(
        seeds=seeds,
        env=env,
        eval_envs=evaluated_here,
        eval_env_factories=eval_env_factories,
        teacher=teacher,
        updater=updater,
        meta=run_meta(cfg, observation_dim, action_dim),
        env_factory=env_factory,
        env_factory_for=partial(batched_env_factory, cfg),
        acting_policy=acting_policy,
    )


def save_run_models(run: VectorizedRun, run_dir: str | Path) -> list[Path]:
    """``<run_dir>/seed_<seed>/models.pt`` per run, loadable by ``experiment.load_policy``."""
    paths = []
    for r, seed in enumerate(run.seeds):
        payload = {"policy": run.updater.policy_module(r).state_dict()}
        human_model = run.updater.human_model_module(r)
        if human_model is not None:
            payload["human_model"] = human_model.state_dict()
        paths.append(
            save_checkpoint(Path(run_dir) / f"seed_{seed}" / "models.pt", payload, run.meta)
        )
    return paths


VECTORIZED_CHECKPOINT = "checkpoint.pt"


def restore_vectorized_state(run: VectorizedRun, run_dir: str | Path) -> tuple[int, torch.Tensor]:
    """Loads the checkpoint the many-seeds recipe writes into ``run``: ``(step, episodes)``.

    Refuses (``CheckpointError``) a checkpoint of another task, method,
    observation, network size, number of seeds or first seed.
    """
    n = len(run.seeds)
    payload, _ = load_checkpoint(
        Path(run_dir) / VECTORIZED_CHECKPOINT, expected_meta={**run.meta, "num_seeds": n}
    )
    if list(payload["seeds"]) != run.seeds:
        raise CheckpointError(
            f"checkpoint holds seeds {list(payload['seeds'])}, this run trains {run.seeds}; "
            "refusing to resume."
        )
    run.updater.load_state_dict(payload["updater"])
    run.teacher.load_state_dict(payload["teacher"])
    return int(payload["step"]), payload["episode"].clone()


class VectorizedSteps:
    """``total_steps`` steps of every run of ``run``; yields ``(transition, info)``.

    ``transition`` holds one row per run (``s_t``, ``a_t``, and at ``"next"``
    the feedback ``h_t`` and what the envs returned); ``info`` is
    :meth:`~torchrl_coach.trainers.vectorized.VectorizedCoachUpdater.step`'s answer.
    Each transition is valid until the next one is asked for.

    Args:
        run: a :class:`VectorizedRun`.
        total_steps: steps of each run.
        overlap: step the envs and oracles in a child process (see the module).
        envs_in_process: with ``overlap``, this many of the envs (the last seeds') step in
            this process after the step's updates, the others in the child, side by side
            (:class:`~torchrl_coach.envs.env_split.SplitEnvStepper`); the same steps.
    """

    def __init__(
        self,
        run: VectorizedRun,
        total_steps: int,
        *,
        overlap: bool = False,
        envs_in_process: int = 0,
    ) -> None:
        self.collector: OverlappedCollector | None = None
        n = len(run.seeds)
        if overlap and not 0 <= envs_in_process < n:
            raise ValueError(
                f"envs_in_process must lie in [0, {n - 1}] for {n} seeds (the env worker "
                f"steps at least one env), got {envs_in_process}."
            )
        if overlap:
            if run.acting_policy is not run.updater.policy:
                raise ValueError("overlap=true runs the COACH methods, not an intervening teacher.")
            if not isinstance(run.teacher, SimulatedTeacher):
                raise ValueError("overlap=true with num_seeds > 1 needs the simulated teacher.")
            factory, local_factory = run.env_factory, None
            if envs_in_process:
                first = n - envs_in_process
                factory = run.env_factory_for(run.seeds[:first])
                local_factory = run.env_factory_for(run.seeds[first:])
            collector = OverlappedCollector(
                factory,
                run.updater.policy,
                run.teacher,
                total_frames=total_steps,
                on_step=run.updater.step,
                template=run.env.base_env.fake_tensordict(),
                oracle=run.teacher.oracle,
                local_env_fn=local_factory,
            )
            self.collector = collector
            self._steps = ((data, collector.last_update) for data in collector)
        else:
            self._steps = _serial_steps(run, int(total_steps))

    def __iter__(self) -> Iterator[tuple[TensorDictBase, dict[str, Any]]]:
        return iter(self._steps)

    def shutdown(self) -> None:
        self._steps.close()
        if self.collector is not None:
            self.collector.shutdown()


def _serial_steps(
    run: VectorizedRun, total_steps: int
) -> Iterator[tuple[TensorDictBase, dict[str, Any]]]:
    updater, env = run.updater, run.env
    td = env.reset()
    for _ in range(total_steps):
        # Run r's policy acts in env r; then each env steps (and, where its episode
        # ended, resets on its own) and the teacher judges the step.
        with timeit("vec/act"):
            td = run.acting_policy(td)
        with timeit("vec/env"):
            data, td = env.step_and_maybe_reset(td)
        with timeit("vec/update"):
            info = updater.step(data)
        yield data, info
