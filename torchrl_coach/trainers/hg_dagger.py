"""HG-DAgger (Kelly et al., 2019): the teacher takes over with its own action where it intervenes.

The interactive-imitation baseline beside D-COACH and BD-COACH, on the same teaching budget:
the teacher intervenes at step ``t`` exactly where the simulated teacher would correct
(probability ``P_h = alpha exp(-tau t)``, some dimension of ``a* - a_t`` beyond ``epsilon``,
and whatever ``teacher.noise`` adds); the intervention replaces the learner's action.

At every step ``t`` (:class:`InterventionPolicy`, then :class:`HGDAggerUpdater`):

1. the learner proposes ``a_t = pi(s_t)``;
2. the teacher judges ``(s_t, a_t)``; where its feedback ``h_t`` is non-zero it intervenes:
   the executed action is the teacher's, ``clip(a*_t)`` (the oracle's action, noisy as
   ``teacher.noise`` says, clipped to the action bounds), else ``a_t``;
3. an intervened step's ``(s_t, clip(a*_t))`` is appended to the aggregated data set ``D``
   (never dropped: it holds every step of the training);
4. if the step was intervened or ``t mod b == 0``, and ``D`` holds a mini-batch: one Adam
   step of TorchRL's :class:`~torchrl.objectives.BCLoss` on a uniform mini-batch of ``D``
   (the regression of :class:`~torchrl_coach.trainers.dagger.DAggerLearner`).

The network, optimiser (Adam, ``policy_lr``), mini-batch size and ``b`` are the COACH
methods'; an update at each intervention and every ``b`` steps is BD-COACH's batch-update
rate. Interventions are logged where the COACH methods log corrections
(``eval/cumulative_corrections``, ``eval/feedback_rate``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Categorical, Composite, TensorDictReplayBuffer, TensorSpec
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _get_reset

from torchrl_coach import settings
from torchrl_coach.teachers.noise import NoisyOracle
from torchrl_coach.teachers.simulated import Teacher
from torchrl_coach.trainers.dagger import DAggerLearner

#: Per step: whether the teacher intervened (its action was executed).
INTERVENED_KEY = "teacher_intervened"
#: Per step: the action the learner proposed (``pi(s_t)``), executed or not.
LEARNER_ACTION_KEY = "learner_action"


def hg_dagger_problems(cfg: DictConfig) -> list[str]:
    """What ``method=hg_dagger`` cannot run with, one line per setting (empty: fine)."""
    problems = []
    if cfg.get("overlap", False) is True:
        problems.append("method=hg_dagger does not run with overlap=true.")
    return problems


class InterventionPolicy(TensorDictModuleBase):
    """Steps 1-2: the learner acts, the teacher takes over where it intervenes.

    Writes the executed action at ``action_key``, the learner's proposal at
    :data:`LEARNER_ACTION_KEY` and whether the teacher intervened at :data:`INTERVENED_KEY`.

    Args:
        policy: the learner ``pi``.
        teacher: decides where to intervene (its feedback on ``(s_t, pi(s_t))`` is non-zero).
        oracle: the teacher's oracle, whose :attr:`~NoisyOracle.last_action` is the action
            the teacher gives (see :func:`~torchrl_coach.teachers.noise.recording_oracle`).
        action_spec: bounds the teacher's action is clipped to.
    """

    def __init__(
        self,
        policy: TensorDictModule,
        teacher: Teacher,
        oracle: NoisyOracle,
        *,
        action_spec: TensorSpec,
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        self.policy, self.teacher, self.oracle = policy, teacher, oracle
        self.action_key = action_key
        self.low, self.high = action_spec.space.low, action_spec.space.high
        self.in_keys = list(policy.in_keys)
        self.out_keys = [action_key, LEARNER_ACTION_KEY, INTERVENED_KEY]
        # The outputs' specs: with them a TorchRL collector sets up its buffers without a
        # trial call, which would ask the teacher about a step that never happens (and
        # advance its P_h clock and random streams).
        self.spec = Composite(
            {
                action_key: action_spec.clone(),
                LEARNER_ACTION_KEY: action_spec.clone(),
                INTERVENED_KEY: Categorical(2, shape=(), dtype=torch.bool),
            }
        )

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        learner = tensordict.get(self.action_key)
        intervene = (self.teacher(tensordict) != 0).any(-1)
        given = self.oracle.last_action.to(learner)
        given = torch.maximum(torch.minimum(given, self.high.to(learner)), self.low.to(learner))
        tensordict.set(LEARNER_ACTION_KEY, learner)
        tensordict.set(self.action_key, torch.where(intervene.unsqueeze(-1), given, learner))
        tensordict.set(INTERVENED_KEY, intervene)
        return tensordict


class EpisodeStartTransform(Transform):
    """Calls the teacher's ``reset`` hook when an episode starts, and does nothing else.

    HG-DAgger's teacher judges the step inside the policy, not in a
    :class:`~torchrl_coach.TeacherTransform`, which is what calls the hook in the COACH runs:
    a stateful oracle restarts and a delayed feedback on the last episode is discarded.
    """

    def __init__(self, teacher: Teacher) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.teacher = teacher

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        mask = None
        if tensordict is not None and tensordict_reset.batch_dims:
            mask = _get_reset(self.parent.reset_keys[0], tensordict)
        self.teacher.reset(mask)
        return tensordict_reset


class HGDAggerUpdater:
    """Steps 3-4, one time step at a time: the interface of :class:`~torchrl_coach.CoachUpdater`.

    Args:
        learner: the regression on ``D`` (its ``dataset`` is ``D``, holding
            ``(observation, action)``; :func:`~torchrl_coach.make_correction_buffer` with a
            capacity of the whole training makes one that draws uniform mini-batches).
        buffer_sampling_rate: ``b``.
    """

    method = "hg_dagger"

    def __init__(
        self,
        learner: DAggerLearner,
        *,
        buffer_sampling_rate: int = 10,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        self.learner = learner
        self.b = settings.buffer_sampling_rate(buffer_sampling_rate)
        self.observation_key, self.action_key = observation_key, action_key
        self.t = 0
        self.counts = {"corrections": 0, "updates": 0}  # corrections: interventions
        self._loss_sum, self._loss_count = torch.zeros(()), 0

    @property
    def dataset(self) -> TensorDictReplayBuffer:
        return self.learner.dataset

    def step(self, transition: TensorDictBase) -> dict[str, Any]:
        """Steps 3-4 for one time step ``t`` (``transition`` holds ``s_t``, the executed
        action and :data:`INTERVENED_KEY`)."""
        if transition.numel() != 1:
            raise ValueError(f"HGDAggerUpdater.step takes one time step, got {transition.numel()}.")
        self.t += 1
        intervened = bool(transition.get(INTERVENED_KEY).any())
        if intervened:
            self.counts["corrections"] += 1
            pair = transition.select(self.observation_key, self.action_key).reshape(-1)
            if self.action_key != "action":  # BCLoss regresses onto "action"
                pair.rename_key_(self.action_key, "action")
            self.dataset.extend(pair)
        update = (intervened or self.t % self.b == 0) and len(self.dataset) >= (
            self.dataset.batch_size
        )
        if update:
            self._loss_sum += self.learner.update()
            self._loss_count += 1
            self.counts["updates"] += 1
        return {"corrected": intervened, "policy_batch_update": int(update)}

    def pop_losses(self) -> dict[str, float]:
        """Mean BC loss since the last call (and resets it)."""
        out = {"loss_bc": float(self._loss_sum) / self._loss_count} if self._loss_count else {}
        self._loss_sum, self._loss_count = torch.zeros(()), 0
        return out

    def state_dict(self) -> dict[str, Any]:
        """The network, its optimizer and the counters (``D`` is saved on its own)."""
        return {
            "method": self.method,
            "t": self.t,
            "counts": dict(self.counts),
            "policy": self.learner.policy.state_dict(),
            "policy_optimizer": self.learner.optimizer.state_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state.get("method") != self.method:
            raise ValueError(
                f"checkpoint is for method {state.get('method')!r}, this updater runs {self.method!r}."
            )
        self.learner.policy.load_state_dict(state["policy"])
        self.learner.optimizer.load_state_dict(state["policy_optimizer"])
        self.t = int(state["t"])
        self.counts = dict(state["counts"])
