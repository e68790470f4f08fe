"""CorrectivePolicyLoss: moving the policy towards corrected actions."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec

from torchrl_coach import settings
from torchrl_coach.objectives.common import CoachLossBase, Reduction, half_squared_error


def corrective_target(
    action: torch.Tensor,
    feedback: torch.Tensor,
    error_magnitude: torch.Tensor | float,
    low: torch.Tensor | float,
    high: torch.Tensor | float,
) -> torch.Tensor:
    """The COACH label ``a_target = clip(a + e * h, low, high)`` (Algorithm 3, lines 8-9)."""
    return torch.clamp(action + error_magnitude * feedback, low, high)


def corrective_policy_loss(
    predicted_action: torch.Tensor,
    action: torch.Tensor,
    feedback: torch.Tensor,
    error_magnitude: torch.Tensor | float,
    low: torch.Tensor | float,
    high: torch.Tensor | float,
    *,
    reduction: Reduction = "mean",
    run_dims: int = 0,
) -> torch.Tensor:
    """``0.5 * mean((pi(s) - clip(a + e h))^2)`` on tensors, the target detached.

    The single update and D-COACH's batch update (``(a, h)`` from the data).
    ``reduction`` and ``run_dims`` as in :func:`~torchrl_coach.objectives.common.half_squared_error`.

    Examples:
        >>> import torch
        >>> from torchrl_coach.objectives.corrective import corrective_policy_loss
        >>> predicted = torch.tensor([[0.2, -0.4]])
        >>> action, feedback = torch.tensor([[0.0, 0.5]]), torch.tensor([[1.0, -1.0]])
        >>> corrective_policy_loss(predicted, action, feedback, 0.3, -1.0, 1.0)
        tensor(0.0925)
    """
    with torch.no_grad():
        target = corrective_target(action, feedback, error_magnitude, low, high)
    return half_squared_error(predicted_action, target, reduction=reduction, run_dims=run_dims)


#: How BD-COACH's batch update reads the human model: ``H(s, a)`` as it is (Algorithm 4,
#: line 16), or rounded to the teacher's alphabet {-1, 0, 1}.
HUMAN_MODEL_FEEDBACK = ("continuous", "rounded")


def rounded_feedback(feedback: torch.Tensor) -> torch.Tensor:
    """``H`` rounded to the teacher's alphabet {-1, 0, 1} (``human_model_feedback=rounded``).

    Half-way values round to even (``torch.round``): 0.5 -> 0, 1.5 -> 2 -> 1.
    """
    return feedback.round().clamp(-1.0, 1.0)


def policy_loss_from_human_model(
    predicted_action: torch.Tensor,
    human_model: Callable[[torch.Tensor], torch.Tensor],
    error_magnitude: torch.Tensor | float,
    low: torch.Tensor | float,
    high: torch.Tensor | float,
    *,
    reduction: Reduction = "mean",
    run_dims: int = 0,
    rounded: bool = False,
) -> torch.Tensor:
    """BD-COACH's batch update of the policy (Algorithm 4, lines 15-17) on tensors.

    ``a = pi(s)`` (detached) and ``h = H(s, a)``: ``human_model(a)`` returns the
    human model's feedback for the replayed states at the actions ``a``. It is
    only read, never trained, here. Then :func:`corrective_policy_loss`.

    ``rounded=True`` labels with ``round(H(s, a))`` clamped to ``[-1, 1]`` instead: a
    dimension the model is unsure of (``|H| < 0.5``) gets no push, one it predicts gets the
    full ``e``, as a correction from the teacher would. Not the thesis' update (it uses ``H``
    as it is); an ablation of what the model's hedged predictions do to the policy.

    Examples:
        >>> import torch
        >>> from torchrl_coach.objectives.corrective import policy_loss_from_human_model
        >>> predicted = torch.zeros(1, 3)
        >>> human_model = lambda action: torch.tensor([[0.3, -0.7, 0.5]])
        >>> policy_loss_from_human_model(predicted, human_model, 1.0, -1.0, 1.0, reduction="none")
        tensor([[0.0450, 0.2450, 0.1250]])
        >>> policy_loss_from_human_model(
        ...     predicted, human_model, 1.0, -1.0, 1.0, reduction="none", rounded=True)
        tensor([[0.0000, 0.5000, 0.0000]])
    """
    target = human_model_target(
        predicted_action.detach(), human_model, error_magnitude, low, high, rounded=rounded
    )
    return half_squared_error(predicted_action, target, reduction=reduction, run_dims=run_dims)


def human_model_target(
    action: torch.Tensor,
    human_model: Callable[[torch.Tensor], torch.Tensor],
    error_magnitude: torch.Tensor | float,
    low: torch.Tensor | float,
    high: torch.Tensor | float,
    *,
    rounded: bool = False,
) -> torch.Tensor:
    """BD-COACH's label ``clip(a + e H(s, a))`` of a replayed state, ``a = pi(s)``
    (Algorithm 4, line 16), not differentiated; ``rounded``: ``H`` rounded as in
    :func:`policy_loss_from_human_model`. ``human_model(a)`` returns ``H(s, a)``."""
    with torch.no_grad():
        feedback = human_model(action)
        if rounded:
            feedback = rounded_feedback(feedback)
        return corrective_target(action, feedback, error_magnitude, low, high)


def _as_vector(value: torch.Tensor | float | list[float], name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float32)
    if t.ndim > 1:
        raise ValueError(f"{name} must be a scalar or one value per action dimension.")
    return t


class CorrectivePolicyLoss(CoachLossBase):
    """The corrective policy loss of D-COACH and BD-COACH.

    ``loss_policy = 0.5 * mean((pi(s) - a_target)^2)`` with the detached target
    ``a_target = clip(a + e * h, low, high)``. Where ``(a, h)`` come from:

    * without a human model: from the tensordict (the executed action at the
      ``action`` key and the feedback at the ``feedback`` key). This is the
      single update at a corrected step, and D-COACH's policy-independent
      batch update from the corrections buffer.
    * with a human model: from the current policy and the human model,
      ``a = pi(s)`` and ``h = H(s, a)``, for the replayed states only. This is
      BD-COACH's policy-dependent batch update (Algorithm 4, lines 15-17); the
      human model is not trained by this loss.

    The arithmetic is :func:`corrective_policy_loss` and
    :func:`policy_loss_from_human_model`, which updaters also call on tensors.

    Args:
        actor_network: the policy, reading the state (its ``in_keys``) and
            writing the action at the ``action`` key.

    Keyword Args:
        error_magnitude: ``e``, a positive scalar or one value per action dimension.
        action_spec: the action's bounded spec; its bounds clip the target.
            Without it, ``action_low``/``action_high`` are used.
        action_low, action_high: bounds of the target. Default to -1 and 1.
        human_model: BD-COACH's human model, to label replayed states. It reads
            the state and the ``action`` key and writes the ``predicted_feedback`` key.
        round_predicted_feedback: label with ``round(H(s, a))`` in ``{-1, 0, 1}``
            rather than ``H(s, a)`` (see :func:`policy_loss_from_human_model`).
            Defaults to ``False``, the thesis' update.
        functional: whether the modules are functionalized (parameters held
            in ``actor_network_params``/``human_model_params``, swappable and
            stackable with ``to_module``/``vmap``, as in TorchRL's losses).
            ``False`` calls the modules as they are, saving the parameter swap
            on the per-step hot path. Defaults to ``True``.
        reduction: ``"mean"`` (the thesis' loss, the default), ``"sum"``, or
            ``"none"`` (one value per element of ``(batch, action)``), as in
            TorchRL's losses.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach import CorrectivePolicyLoss, make_policy
        >>> policy = make_policy(observation_dim=6, action_dim=4)
        >>> loss = CorrectivePolicyLoss(policy, error_magnitude=0.1)
        >>> step = TensorDict(
        ...     observation=torch.randn(1, 6),
        ...     action=torch.zeros(1, 4),
        ...     feedback=torch.tensor([[1.0, 0.0, -1.0, 0.0]]),
        ...     batch_size=[1],
        ... )
        >>> loss(step)["loss_policy"].backward()

        Other keys, the TorchRL way:

        >>> policy = make_policy(6, 4, observation_key="obs", action_key="act")
        >>> loss = CorrectivePolicyLoss(policy, error_magnitude=0.1, reduction="none")
        >>> loss.set_keys(action="act", feedback="h")
        >>> step = TensorDict(obs=torch.randn(1, 6), act=torch.zeros(1, 4),
        ...                   h=torch.ones(1, 4), batch_size=[1])
        >>> loss(step)["loss_policy"].shape
        torch.Size([1, 4])
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys this loss reads.

        Attributes:
            action (NestedKey): the executed action in the data, and the key
                the policy writes its action at. Defaults to ``"action"``.
            feedback (NestedKey): the teacher's feedback ``h``. Defaults to ``"feedback"``.
            predicted_feedback (NestedKey): where the human model writes ``H(s, a)``.
                Defaults to ``"predicted_feedback"``.
        """

        action: NestedKey = "action"
        feedback: NestedKey = "feedback"
        predicted_feedback: NestedKey = "predicted_feedback"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_policy"]

    actor_network: TensorDictModule
    actor_network_params: TensorDictParams | None
    human_model: TensorDictModule | None
    human_model_params: TensorDictParams | None

    def __init__(
        self,
        actor_network: TensorDictModule,
        *,
        error_magnitude: torch.Tensor | float | list[float],
        action_spec: TensorSpec | None = None,
        action_low: torch.Tensor | float = -1.0,
        action_high: torch.Tensor | float = 1.0,
        human_model: TensorDictModule | None = None,
        round_predicted_feedback: bool = False,
        functional: bool = True,
        reduction: Reduction | None = None,
    ) -> None:
        super().__init__(functional=functional, reduction=reduction)
        self.round_predicted_feedback = bool(round_predicted_feedback)
        action_dim = None if action_spec is None else action_spec.shape[-1]
        e = _as_vector(settings.error_magnitude(error_magnitude, action_dim=action_dim), "e")
        if action_spec is not None:
            action_low, action_high = action_spec.space.low, action_spec.space.high
        self.register_buffer("error_magnitude", e)
        self.register_buffer("action_low", _as_vector(action_low, "action_low"))
        self.register_buffer("action_high", _as_vector(action_high, "action_high"))
        self._register(actor_network, "actor_network")
        self._register(human_model, "human_model")

    @property
    def uses_human_model(self) -> bool:
        return self.human_model is not None

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = list(self.actor_network.in_keys)
        if self.uses_human_model:  # the states the human model reads besides the action
            keys += [k for k in self._human_model_state_keys() if k not in keys]
        else:
            keys += [self.tensor_keys.action, self.tensor_keys.feedback]
        return keys

    def _human_model_state_keys(self) -> list[NestedKey]:
        return [k for k in self.human_model.in_keys if k != self.tensor_keys.action]

    def _human_model_feedback(
        self, tensordict: TensorDictBase, action: torch.Tensor
    ) -> torch.Tensor:
        """``H(s, a)`` for the states in ``tensordict`` at the actions ``action``."""
        inputs = tensordict.select(*self._human_model_state_keys())
        inputs.set(self.tensor_keys.action, action)
        with self._params("human_model"):
            return self.human_model(inputs).get(self.tensor_keys.predicted_feedback)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        inputs = tensordict.select(*self.actor_network.in_keys)
        with self._params("actor_network"):
            predicted = self.actor_network(inputs).get(self.tensor_keys.action)
        bounds = (self.error_magnitude, self.action_low, self.action_high)
        if self.uses_human_model:
            loss = policy_loss_from_human_model(
                predicted,
                lambda action: self._human_model_feedback(tensordict, action),
                *bounds,
                reduction=self.reduction,
                rounded=self.round_predicted_feedback,
            )
        else:
            action = tensordict.get(self.tensor_keys.action)
            feedback = tensordict.get(self.tensor_keys.feedback)
            loss = corrective_policy_loss(
                predicted, action, feedback, *bounds, reduction=self.reduction
            )
        return TensorDict({"loss_policy": loss}, batch_size=[])
