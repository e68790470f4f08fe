"""``recipes/train.py method=hg_dagger``: HG-DAgger built as a run of the recipe's loop.

The recipe's collector loop, evaluations, logs, checkpoints and ``resume=`` serve HG-DAgger as
they serve the COACH methods: :func:`build_hg_dagger_run` returns the same
:class:`~torchrl_coach.runs.experiment.Run`, with the intervening teacher as the collector's
``acting_policy`` (the learner alone is evaluated and saved) and
:class:`~torchrl_coach.trainers.hg_dagger.HGDAggerUpdater` as its updater.
"""

from __future__ import annotations

import warnings

import torch
from omegaconf import DictConfig
from torchrl.envs import TransformedEnv

from torchrl_coach.data.buffer import make_correction_buffer
from torchrl_coach.modules.models import make_policy
from torchrl_coach.runs.experiment import (
    EVAL_SEED_OFFSET,
    Run,
    base_env_factory,
    make_simulated_teacher,
    run_meta,
)
from torchrl_coach.teachers.noise import recording_oracle
from torchrl_coach.teachers.simulated import Teacher
from torchrl_coach.trainers.dagger import DAggerLearner
from torchrl_coach.trainers.hg_dagger import (
    EpisodeStartTransform,
    HGDAggerUpdater,
    InterventionPolicy,
)


def build_hg_dagger_run(cfg: DictConfig, *, teacher: Teacher | None = None) -> Run:
    """The env, the intervening teacher, the learner, ``D`` and the updater of one run."""
    seed = int(cfg.seed)
    torch.manual_seed(seed)
    if teacher is None:
        teacher = make_simulated_teacher(cfg, seed)
    oracle = recording_oracle(teacher, [seed])
    env_factory = base_env_factory(cfg, seed)
    # no TeacherTransform: the teacher judges in the policy; only its episode-start hook here
    env = TransformedEnv(env_factory(), EpisodeStartTransform(teacher))
    eval_env_factory = base_env_factory(cfg, seed + EVAL_SEED_OFFSET)
    eval_env = eval_env_factory()
    observation_dim = env.observation_spec["observation"].shape[-1]
    action_dim = env.action_spec.shape[-1]
    policy = make_policy(observation_dim, action_dim, num_cells=cfg.policy_cells)
    # D keeps every intervention: a capacity of the whole training, uniform mini-batches
    with warnings.catch_warnings():  # the storage announces its size when first written
        dataset = make_correction_buffer(int(cfg.total_steps), batch_size=int(cfg.batch_size))
    learner = DAggerLearner(policy, dataset, lr=float(cfg.policy_lr), label_key="action")
    updater = HGDAggerUpdater(learner, buffer_sampling_rate=int(cfg.buffer_sampling_rate))
    return Run(
        env=env,
        eval_env=eval_env,
        eval_env_factory=eval_env_factory,
        teacher=teacher,
        policy=policy,
        human_model=None,
        buffer=dataset,
        updater=updater,
        meta=run_meta(cfg, observation_dim, action_dim),
        env_factory=env_factory,
        acting_policy=InterventionPolicy(policy, teacher, oracle, action_spec=env.action_spec),
    )
