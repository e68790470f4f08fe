"""HumanModelLoss: teaching the human model H(s, a) to predict corrections."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey

from torchrl_coach.objectives.common import CoachLossBase, Reduction, half_squared_error


class HumanModelLoss(CoachLossBase):
    """Regression of the human model ``H(s, a)`` onto the teacher's feedback.

    ``loss_human_model = 0.5 * mean((H(s, a) - h)^2)`` over a mini-batch of
    ``(s, a, h)`` from the corrections buffer (BD-COACH, Algorithm 4 line 14).

    Args:
        human_model: a module reading the state and action keys (by default
            ``"observation"`` and ``"action"``) and writing the predicted
            feedback in ``[-1, 1]`` at the ``predicted_feedback`` key.

    Keyword Args:
        functional: whether the module is functionalized (its parameters held
            in ``human_model_params``, as in TorchRL's losses, which lets them
            be swapped or stacked with ``to_module``/``vmap``). ``False`` calls
            the module as it is, which saves the parameter swap at every call
            on the per-step hot path. Defaults to ``True``.
        reduction: ``"mean"`` (the thesis' loss, the default), ``"sum"``, or
            ``"none"`` (one value per element of ``(batch, action)``), as in
            TorchRL's losses.

    The arithmetic is :func:`human_model_loss`, which updaters also call on tensors.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach import HumanModelLoss, make_human_model
        >>> human_model = make_human_model(observation_dim=6, action_dim=4)
        >>> loss = HumanModelLoss(human_model)
        >>> batch = TensorDict(
        ...     observation=torch.randn(20, 6),
        ...     action=torch.rand(20, 4) * 2 - 1,
        ...     feedback=torch.randint(-1, 2, (20, 4)).float(),
        ...     batch_size=[20],
        ... )
        >>> out = loss(batch)
        >>> out["loss_human_model"].backward()
        >>> sorted(out.keys())
        ['loss_human_model']
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys this loss reads.

        Attributes:
            feedback (NestedKey): the teacher's feedback ``h``. Defaults to ``"feedback"``.
            predicted_feedback (NestedKey): where the human model writes its
                prediction. Defaults to ``"predicted_feedback"``.
        """

        feedback: NestedKey = "feedback"
        predicted_feedback: NestedKey = "predicted_feedback"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_human_model"]

    human_model: TensorDictModule
    human_model_params: TensorDictParams | None

    def __init__(
        self,
        human_model: TensorDictModule,
        *,
        functional: bool = True,
        reduction: Reduction | None = None,
    ) -> None:
        super().__init__(functional=functional, reduction=reduction)
        self._register(human_model, "human_model")

    @property
    def in_keys(self) -> list[NestedKey]:
        return [*self.human_model.in_keys, self.tensor_keys.feedback]

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        feedback = tensordict.get(self.tensor_keys.feedback)
        inputs = tensordict.select(*self.human_model.in_keys)
        with self._params("human_model"):
            predicted = self.human_model(inputs).get(self.tensor_keys.predicted_feedback)
        loss = human_model_loss(predicted, feedback, reduction=self.reduction)
        return TensorDict({"loss_human_model": loss}, batch_size=[])


def human_model_loss(
    predicted_feedback: torch.Tensor,
    feedback: torch.Tensor,
    *,
    reduction: Reduction = "mean",
    run_dims: int = 0,
) -> torch.Tensor:
    """``0.5 * mean((H(s, a) - h)^2)`` on tensors (Algorithm 4, line 14).

    ``reduction`` and ``run_dims`` as in :func:`~torchrl_coach.objectives.common.half_squared_error`.
    """
    return half_squared_error(predicted_feedback, feedback, reduction=reduction, run_dims=run_dims)
