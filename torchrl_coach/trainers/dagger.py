"""DAgger (Algorithm 1 of the thesis), general version, with the task's scripted oracle as expert.

The pieces, in the order Algorithm 1 uses them:

* :func:`dagger_beta`: ``beta_i`` of line 8 (1 at ``i = 1``, line 2);
* :class:`ExpertLabelTransform`: the expert's action ``pi*(s)`` for every state the
  environment emits, so that every visited state is labelled (line 11);
* :class:`MixturePolicy`: ``pi_i = beta_i pi* + (1 - beta_i) pi_hat_i`` (line 8), acting;
* :func:`make_aggregate_dataset` and :class:`DAggerLearner`: the aggregated dataset
  ``D`` (line 12) in a TorchRL replay buffer, and the regression of ``pi_hat_{i+1}``
  on it (line 13) with TorchRL's behaviour-cloning loss.

:mod:`torchrl_coach.runs.dagger_training` runs them as the ``method=dagger`` recipe.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import (
    Composite,
    LazyTensorStorage,
    RoundRobinWriter,
    SamplerWithoutReplacement,
    TensorDictReplayBuffer,
    Unbounded,
)
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _get_reset
from torchrl.objectives import BCLoss

from torchrl_coach.envs import make_oracle
from torchrl_coach.teachers.noise import noisy_oracle
from torchrl_coach.teachers.simulated import Oracle

BETA_SCHEDULES = ("decay", "constant")
#: Where the expert's label ``pi*(s)`` of the current state is written.
EXPERT_ACTION_KEY = "expert_action"
#: Per step: whether the expert's action was the one executed.
EXPERT_ACTED_KEY = "expert_acted"


@dataclass(frozen=True)
class DAggerSettings:
    """``dagger.*`` of the config, checked (see :func:`dagger_problems`)."""

    iterations: int  # N
    steps_per_iteration: int  # T
    beta: float  # p
    beta_schedule: str
    epochs: int
    validation_episodes: int

    @property
    def total_steps(self) -> int:
        return self.iterations * self.steps_per_iteration


def _iterations(cfg: DictConfig) -> Any:
    d = cfg.dagger
    if d.get("iterations") is not None:
        return d.iterations
    t, total = d.steps_per_iteration, cfg.total_steps
    if isinstance(t, int) and isinstance(total, int) and t >= 1 and total % t == 0:
        return total // t
    return None


def dagger_problems(cfg: DictConfig) -> list[str]:
    """What is wrong with a ``method=dagger`` config, one line per setting (empty: fine)."""
    d = cfg.get("dagger")
    if d is None:
        return ["method=dagger needs the dagger.* settings (configs/method/dagger.yaml)."]
    problems = []
    for name in ("steps_per_iteration", "epochs", "validation_episodes"):
        value = d.get(name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            problems.append(f"dagger.{name}={value!r}: must be an integer >= 1.")
    n = d.get("iterations")
    if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 1):
        problems.append(f"dagger.iterations={n!r}: must be an integer >= 1, or null.")
    elif not problems:
        t, total = d.steps_per_iteration, cfg.total_steps
        if n is None and total % t:
            problems.append(
                f"dagger.iterations=null takes N = total_steps / dagger.steps_per_iteration, "
                f"but total_steps={total} is not a multiple of T={t}."
            )
        elif n is not None and n * t != total:
            problems.append(
                f"dagger.iterations={n} x dagger.steps_per_iteration={t} = {n * t} env steps, "
                f"but total_steps={total}: make them agree (or set dagger.iterations=null)."
            )
    beta = d.get("beta")
    if not isinstance(beta, (int, float)) or isinstance(beta, bool) or not 0.0 <= beta <= 1.0:
        problems.append(f"dagger.beta={beta!r}: p must lie in [0, 1].")
    if d.get("beta_schedule") not in BETA_SCHEDULES:
        problems.append(
            f"dagger.beta_schedule={d.get('beta_schedule')!r}: choose one of {list(BETA_SCHEDULES)}."
        )
    if cfg.get("num_seeds", 1) != 1:
        problems.append(
            "method=dagger trains one seed per process (num_seeds=1); run seeds as a multirun, "
            "e.g. -m seed=0,1,2."
        )
    if cfg.get("overlap", False) is True:
        problems.append("method=dagger does not run with overlap=true.")
    if cfg.get("resume"):
        problems.append("method=dagger runs cannot be resumed (resume=null).")
    if cfg.get("video", {}).get("every_n_evals", 0):
        problems.append("method=dagger records no videos (video.every_n_evals=0).")
    return problems


def dagger_settings(cfg: DictConfig) -> DAggerSettings:
    """The checked ``dagger.*`` settings; raises ``ValueError`` listing every bad one."""
    problems = dagger_problems(cfg)
    if problems:
        raise ValueError("invalid configuration:\n  - " + "\n  - ".join(problems))
    d = cfg.dagger
    return DAggerSettings(
        iterations=int(_iterations(cfg)),
        steps_per_iteration=int(d.steps_per_iteration),
        beta=float(d.beta),
        beta_schedule=str(d.beta_schedule),
        epochs=int(d.epochs),
        validation_episodes=int(d.validation_episodes),
    )


def dagger_beta(i: int, p: float, schedule: str) -> float:
    """``beta_i`` for iteration ``i = 1, ..., N``.

    ``beta_1 = 1``: line 2 makes ``pi_hat_1 = pi*``, so ``pi_1`` is the expert in either
    version of the algorithm. Then ``p`` at every iteration (``"constant"``; ``p = 0`` is
    the simple version, line 5) or ``p^(i-1)`` (``"decay"``).
    """
    if i < 1:
        raise ValueError(f"DAgger iterations count from 1, got i={i}.")
    if schedule not in BETA_SCHEDULES:
        raise ValueError(f"beta schedule {schedule!r}: choose one of {list(BETA_SCHEDULES)}.")
    if i == 1:
        return 1.0
    return float(p) if schedule == "constant" else float(p) ** (i - 1)


def make_expert(cfg: DictConfig) -> Oracle:
    """The expert ``pi*``: the task's oracle, the one the simulated teacher is given.

    The single place the DAgger path makes its oracle: ``teacher.oracle_action`` chooses
    which action it reports (raw, clipped or normalized), as for
    :func:`~torchrl_coach.runs.experiment.make_simulated_teacher`.
    """
    oracle = make_oracle(
        cfg.env.name,
        strategy=cfg.env.get("strategy"),
        oracle_action=str(cfg.teacher.get("oracle_action", "raw")),
    )
    # teacher.noise.action_std: Gaussian noise on the expert's labels (and actions it executes)
    return noisy_oracle(oracle, cfg.teacher.get("noise"), int(cfg.seed))


class ExpertLabelTransform(Transform):
    """Writes the expert's action ``pi*(s)`` at ``label_key`` for every state the env emits.

    At reset the label of the first state, after each step that of the next state: the
    state ``s_t`` the agent acts in therefore carries its label, whoever then acts. The
    oracle's ``reset`` hook is called when an episode starts. The label's spec is
    unbounded: an oracle may report actions beyond the action bounds.
    """

    def __init__(
        self, oracle: Oracle, *, label_key: NestedKey = EXPERT_ACTION_KEY, action_key="action"
    ) -> None:
        super().__init__(in_keys=[], out_keys=[label_key])
        self.oracle = oracle
        self.label_key = label_key
        self.action_key = action_key
        self.labels_given = 0  # oracle calls, one per state emitted

    def _label(self, tensordict: TensorDictBase) -> torch.Tensor:
        self.labels_given += max(tensordict.numel(), 1)
        return self.oracle.action(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        action_spec = self.parent.full_action_spec[self.action_key]
        observation_spec[self.label_key] = Unbounded(
            shape=action_spec.shape, dtype=action_spec.dtype, device=action_spec.device
        )
        return observation_spec

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.label_key, self._label(next_tensordict).to(tensordict.device))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        mask = None
        if tensordict is not None and tensordict_reset.batch_dims:
            mask = _get_reset(self.parent.reset_keys[0], tensordict)
        self.oracle.reset(mask)
        tensordict_reset.set(self.label_key, self._label(tensordict_reset))
        return tensordict_reset


class MixturePolicy(TensorDictModuleBase):
    """``pi_i = beta_i pi* + (1 - beta_i) pi_hat_i`` of Algorithm 1, line 8.

    A per-step choice, not a weighted average of the two actions: at each step the
    expert's action is executed with probability ``beta`` and the learner's otherwise.
    The thesis reads the line this way: with it "the expert policy pi* is able to
    collect part of the next dataset by itself", all of it at ``beta = 1`` and none at
    ``beta = 0``; an average of the two actions would leave neither policy collecting
    any step by itself. The draws come from the policy's own generator.

    Reads the observation (for ``pi_hat``) and the expert's label of the state (written
    by :class:`ExpertLabelTransform`); writes the executed action and, at
    :data:`EXPERT_ACTED_KEY`, whether it was the expert's.
    """

    def __init__(
        self,
        policy: TensorDictModule,
        *,
        beta: float = 1.0,
        seed: int = 0,
        label_key: NestedKey = EXPERT_ACTION_KEY,
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        self.policy = policy
        self.beta = float(beta)
        self.label_key, self.action_key = label_key, action_key
        self.in_keys = [*policy.in_keys, label_key]
        self.out_keys = [action_key, EXPERT_ACTED_KEY]
        self.generator = torch.Generator().manual_seed(int(seed))

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # always drawn, also at beta = 0 or 1, so that the stream does not depend on beta
        u = torch.rand(tensordict.batch_size, generator=self.generator)
        expert = u < self.beta
        tensordict = self.policy(tensordict)
        learner = tensordict.get(self.action_key)
        label = tensordict.get(self.label_key).to(learner)
        tensordict.set(self.action_key, torch.where(expert.unsqueeze(-1), label, learner))
        tensordict.set(EXPERT_ACTED_KEY, expert)
        return tensordict


def make_aggregate_dataset(capacity: int, *, batch_size: int = 20) -> TensorDictReplayBuffer:
    """``D`` of Algorithm 1: every ``(s, pi*(s))`` labelled so far, in a TorchRL replay buffer.

    ``capacity`` should hold all ``N T`` labels: line 12 aggregates, nothing is dropped.
    Mini-batches are drawn without replacement, so that iterating the buffer is one epoch
    over ``D`` (a new order whenever ``D`` has grown).
    """
    if not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity must be a positive integer, got {capacity!r}.")
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity),
        sampler=SamplerWithoutReplacement(drop_last=False),
        writer=RoundRobinWriter(),
        batch_size=batch_size,
    )


class DAggerLearner:
    """Lines 11-13 of Algorithm 1: label, aggregate, train ``pi_hat_{i+1}`` on ``D``.

    The regression is TorchRL's :class:`~torchrl.objectives.BCLoss` with the mean
    squared error between ``pi_hat(s)`` and ``pi*(s)`` (the loss for a deterministic
    continuous actor; the COACH losses halve it, which Adam's steps do not see, up to its
    epsilon), one Adam step per mini-batch, ``epochs`` passes over ``D`` per
    iteration. ``pi_hat_{i+1}`` starts from ``pi_hat_i``'s weights and optimizer state
    (Algorithm 1 does not say; retraining from scratch would discard what ``D`` already
    taught for no gain in what the loss sees).

    Args:
        policy: ``pi_hat``, the network that acts (with probability ``1 - beta_i``).
        dataset: ``D`` (see :func:`make_aggregate_dataset`).
        lr: Adam's learning rate (the COACH methods' ``policy_lr``).
        epochs: passes over ``D`` per iteration.
    """

    def __init__(
        self,
        policy: TensorDictModule,
        dataset: TensorDictReplayBuffer,
        *,
        lr: float = 1e-3,
        epochs: int = 1,
        observation_key: NestedKey = "observation",
        label_key: NestedKey = EXPERT_ACTION_KEY,
    ) -> None:
        if not lr > 0:
            raise ValueError(f"policy_lr must be > 0, got {lr}.")
        if not isinstance(epochs, int) or epochs < 1:
            raise ValueError(f"epochs must be a positive integer, got {epochs!r}.")
        self.policy, self.dataset, self.epochs = policy, dataset, epochs
        self.observation_key, self.label_key = observation_key, label_key
        # BCLoss has no functional=False; its parameters are the policy's own tensors
        # (tested), so the acting network is the one trained. Its constructor warns about
        # a target-parameter name it never uses.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="The name target_actor_network_params")
            self.loss = BCLoss(policy, loss_function="l2")
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=lr)
        self.counts = {"labels": 0, "updates": 0, "iterations": 0}

    def aggregate(self, rollout: TensorDictBase) -> int:
        """Lines 11-12: ``D_i = {(s, pi*(s))}`` of the visited states, appended to ``D``."""
        flat = rollout.reshape(-1)
        data = flat.select(self.observation_key).set("action", flat.get(self.label_key))
        self.dataset.extend(data)
        self.counts["labels"] += flat.numel()
        return flat.numel()

    def update(self) -> torch.Tensor:
        """One Adam step of the regression on a mini-batch of ``D``; returns its loss."""
        loss = self.loss(self.dataset.sample())["loss_bc"]
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        self.counts["updates"] += 1
        return loss.detach()

    def train(self) -> float:
        """Line 13: ``epochs`` passes over ``D``; returns the mean loss of the mini-batches."""
        total, n = torch.zeros(()), 0
        for _ in range(self.epochs):
            # one epoch: the sampler without replacement runs out after ceil(|D| / batch)
            for _ in range(math.ceil(len(self.dataset) / self.dataset.batch_size)):
                total += self.update()
                n += 1
        self.counts["iterations"] += 1
        return float(total) / max(n, 1)


def run_dagger(
    env: EnvBase,
    mixture: MixturePolicy,
    learner: DAggerLearner,
    settings: DAggerSettings,
    *,
    after_collect: Callable[[int, float, TensorDictBase], None] | None = None,
    after_train: Callable[[int, float, TensorDictBase, float], None] | None = None,
) -> None:
    """Lines 3-14 of Algorithm 1 on ``env`` (which carries an :class:`ExpertLabelTransform`).

    For ``i = 1 .. N``: ``beta_i`` (lines 2, 8); ``T`` steps of ``pi_i`` from a fresh
    episode, episodes restarting as they end (line 10; the rollout's states carry the
    expert's labels, line 11); ``after_collect(i, beta_i, rollout)``, with ``pi_hat_i``
    unchanged; ``D_i`` aggregated into ``D`` (line 12) and ``pi_hat_{i+1}`` trained on
    ``D`` (line 13); ``after_train(i, beta_i, rollout, mean loss)``.
    """
    for i in range(1, settings.iterations + 1):
        beta = dagger_beta(i, settings.beta, settings.beta_schedule)
        mixture.beta = beta
        rollout = env.rollout(
            settings.steps_per_iteration, mixture, break_when_any_done=False, auto_reset=True
        )
        if after_collect is not None:
            after_collect(i, beta, rollout)
        learner.aggregate(rollout)
        loss = learner.train()
        if after_train is not None:
            after_train(i, beta, rollout, loss)


class BestOnValidation:
    """Line 15: keeps the ``pi_hat_i`` with the best validation score seen so far.

    Scores compare as tuples, e.g. (success rate, minus the mean episode length: an
    episode ends at success, so the shorter the sooner); on a tie the later network wins,
    having been trained on more of ``D``.
    """

    def __init__(self) -> None:
        self.score: tuple[float, ...] | None = None
        self.index = 0
        self.state: dict[str, torch.Tensor] | None = None

    def offer(self, index: int, score: tuple[float, ...], policy: TensorDictModule) -> bool:
        """Keeps a copy of ``policy``'s weights if ``score`` is at least the best; says so."""
        if self.score is not None and score < self.score:
            return False
        self.score, self.index = tuple(score), index
        self.state = {k: v.detach().clone() for k, v in policy.state_dict().items()}
        return True
