"""Many independent HG-DAgger runs in one process, updated together.

Per run this is :class:`~torchrl_coach.trainers.hg_dagger.HGDAggerUpdater` (steps 3-4 of
:mod:`~torchrl_coach.trainers.hg_dagger`): an intervened step's ``(s_t, clip(a*_t))`` joins
the run's aggregated data set ``D``, and at an intervention or every ``b`` steps, once ``D``
holds a mini-batch, one Adam step of the behaviour-cloning regression on a uniform
mini-batch of ``D``. The runs are stacked as the COACH runs are
(:mod:`~torchrl_coach.trainers.vectorized`): one batched call for the runs that update,
each with its own network, optimizer state, data set and sampling stream.

The regression is the loss TorchRL's :class:`~torchrl.objectives.BCLoss` computes for the
single run (``loss_function="l2"``: the mean squared error over the mini-batch and the
action dimensions), reduced per run: ``BCLoss`` evaluates one module, not a stack.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from torchrl_coach import settings
from torchrl_coach.data.stacked import StackedCorrectionBuffer
from torchrl_coach.modules.stacked import StackedMLP, StackedPolicy
from torchrl_coach.trainers.hg_dagger import INTERVENED_KEY
from torchrl_coach.trainers.masked_adam import MaskedAdam
from torchrl_coach.trainers.vectorized import StackedUpdates

#: What each entry of a run's ``D`` holds.
DATASET_KEYS = ("observation", "action")


def regression_loss(predicted: torch.Tensor, *, target: torch.Tensor) -> torch.Tensor:
    """``BCLoss``'s mean squared error, one value per run (inputs ``(R, batch, action)``)."""
    return F.mse_loss(predicted, target, reduction="none").flatten(1).mean(1)


class VectorizedHGDAggerUpdater(StackedUpdates):
    """HG-DAgger's data set and regression for ``R`` runs, one time step of all of them at a time.

    Args:
        policies: one learner per run (their initial parameters are copied).
        dataset: the runs' data sets ``D`` (``keys=DATASET_KEYS``, a capacity of the whole
            training: ``D`` keeps every intervention).
        buffer_sampling_rate: ``b``.
        policy_lr: Adam's learning rate.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach import make_policy
        >>> from torchrl_coach.data.stacked import StackedCorrectionBuffer
        >>> from torchrl_coach.trainers.vectorized_hg_dagger import (
        ...     DATASET_KEYS, VectorizedHGDAggerUpdater)
        >>> updater = VectorizedHGDAggerUpdater(
        ...     policies=[make_policy(6, 4) for _ in range(3)],
        ...     dataset=StackedCorrectionBuffer(3, 100, batch_size=1, keys=DATASET_KEYS))
        >>> step = TensorDict(observation=torch.randn(3, 6), action=torch.zeros(3, 4),
        ...                   teacher_intervened=torch.tensor([True, False, True]),
        ...                   batch_size=[3])
        >>> updater.step(step)["policy_batch_update"].tolist()
        [1, 0, 1]
    """

    method = "hg_dagger"

    def __init__(
        self,
        *,
        policies: Sequence[TensorDictModule],
        dataset: StackedCorrectionBuffer,
        buffer_sampling_rate: int = 10,
        policy_lr: float = 1e-3,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__(len(policies))
        if dataset.num_runs != self.num_runs:
            raise ValueError(f"the data set holds {dataset.num_runs} runs, not {self.num_runs}.")
        if tuple(dataset.keys) != DATASET_KEYS:
            raise ValueError(f"the data set must hold {DATASET_KEYS}, not {dataset.keys}.")
        self.buffer = dataset
        self.b = settings.buffer_sampling_rate(buffer_sampling_rate)
        self.observation_key, self.action_key = observation_key, action_key
        self.policy_net = StackedMLP(policies)
        self.policy = StackedPolicy(self.policy_net)
        self.policy_optimizer = MaskedAdam(
            self.policy_net.params, lr=settings.learning_rate(policy_lr, "policy_lr")
        )
        self.human_model_net, self.human_model_optimizer = None, None
        self.t = 0
        zeros = partial(torch.zeros, self.num_runs, dtype=torch.long)
        self.counts = {"corrections": zeros(), "updates": zeros()}  # corrections: interventions

    def step(self, transition: TensorDictBase) -> dict[str, torch.Tensor]:
        """Steps 3-4 for time step ``t`` of every run (``transition`` has ``R`` rows holding
        ``s_t``, the executed action and :data:`INTERVENED_KEY`)."""
        if transition.batch_size != (self.num_runs,):
            raise ValueError(
                f"VectorizedHGDAggerUpdater.step takes one time step of each of the "
                f"{self.num_runs} runs, got batch size {tuple(transition.batch_size)}."
            )
        self.t += 1
        intervened = transition.get(INTERVENED_KEY).reshape(self.num_runs)
        self.counts["corrections"] += intervened
        runs = intervened.nonzero().squeeze(-1)
        if len(runs):
            pair = (transition.get(self.observation_key), transition.get(self.action_key))
            self.buffer.add(runs, {k: v[runs] for k, v in zip(DATASET_KEYS, pair)})
        update = (intervened | (self.t % self.b == 0)) & (self.buffer.lengths() >= self.batch_size)
        runs = update.nonzero().squeeze(-1)
        if len(runs):
            self._regression(runs)
        return {"corrected": intervened, "policy_batch_update": update.long()}

    def _regression(self, runs: torch.Tensor) -> None:
        batch = self.buffer.sample(runs)
        dense = self._dense(runs)
        obs, target = (self._pad(runs, batch[k]) if dense else batch[k] for k in DATASET_KEYS)
        loss_of = partial(regression_loss, target=target)
        self._optimize(
            "loss_bc", self.policy_net, self.policy_optimizer, runs, [obs], loss_of, dense
        )
        self.counts["updates"][runs] += 1
