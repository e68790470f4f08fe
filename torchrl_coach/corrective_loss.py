"""CorrectivePolicyLoss: moving the policy towards corrected actions."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec

from torchrl_coach import settings
from torchrl_coach._loss_base import CoachLossBase, half_mean_squared_error


def corrective_target(
    action: torch.Tensor,
    feedback: torch.Tensor,
    error_magnitude: torch.Tensor | float,
    low: torch.Tensor | float,
    high: torch.Tensor | float,
) -> torch.Tensor:
    """The COACH label ``a_target = clip(a + e * h, low, high)`` (Algorithm 3, lines 8-9)."""
    return torch.clamp(action + error_magnitude * feedback, low, high)


def _as_vector(value: torch.Tensor | float | list[float], name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float32)
    if t.ndim > 1:
        raise ValueError(f"{name} must be a scalar or one value per action dimension.")
    return t


class CorrectivePolicyLoss(CoachLossBase):
    """The corrective policy loss of D-COACH and BD-COACH.

    ``loss_policy = 0.5 * mean((pi(s) - a_target)^2)`` with the detached target
    ``a_target = clip(a + e * h, low, high)``. Where ``(a, h)`` come from:

    * without a human model: from the tensordict (the executed action at
      ``"action"`` and the feedback at ``"feedback"``). This is the single
      update at a corrected step, and D-COACH's policy-independent batch update
      from the corrections buffer.
    * with a human model: from the current policy and the human model,
      ``a = pi(s)`` and ``h = H(s, a)``, for the replayed states only. This is
      BD-COACH's policy-dependent batch update (Algorithm 4, lines 15-17); the
      human model is not trained by this loss.

    Args:
        actor_network: the policy, reading ``"observation"`` and writing the
            action key.

    Keyword Args:
        error_magnitude: ``e``, a positive scalar or one value per action dimension.
        action_spec: the action's bounded spec; its bounds clip the target.
            Without it, ``action_low``/``action_high`` are used.
        action_low, action_high: bounds of the target. Default to -1 and 1.
        human_model: BD-COACH's human model, to label replayed states.
        functional: whether the modules are functionalized (parameters held
            in ``actor_network_params``/``human_model_params``, swappable and
            stackable with ``to_module``/``vmap``, as in TorchRL's losses).
            ``False`` calls the modules as they are, saving the parameter swap
            on the per-step hot path. Defaults to ``True``.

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
    target_actor_network_params: TensorDictParams | None
    human_model: TensorDictModule | None
    human_model_params: TensorDictParams | None
    target_human_model_params: TensorDictParams | None

    def __init__(
        self,
        actor_network: TensorDictModule,
        *,
        error_magnitude: torch.Tensor | float | list[float],
        action_spec: TensorSpec | None = None,
        action_low: torch.Tensor | float = -1.0,
        action_high: torch.Tensor | float = 1.0,
        human_model: TensorDictModule | None = None,
        functional: bool = True,
    ) -> None:
        super().__init__(functional=functional)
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
        if not self.uses_human_model:
            keys += [self.tensor_keys.action, self.tensor_keys.feedback]
        return keys

    def target(self, tensordict: TensorDictBase, policy_action: torch.Tensor) -> torch.Tensor:
        """The detached target ``clip(a + e * h)`` for the states in ``tensordict``."""
        with torch.no_grad():
            if self.uses_human_model:
                action = policy_action.detach()
                inputs = tensordict.select(
                    *(k for k in self.human_model.in_keys if k != self.tensor_keys.action)
                )
                inputs.set(self.tensor_keys.action, action)
                # no_grad: the human model is only read here, never trained.
                with self._params("human_model"):
                    feedback = self.human_model(inputs).get(self.tensor_keys.predicted_feedback)
            else:
                action = tensordict.get(self.tensor_keys.action)
                feedback = tensordict.get(self.tensor_keys.feedback)
            return corrective_target(
                action, feedback, self.error_magnitude, self.action_low, self.action_high
            )

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        inputs = tensordict.select(*self.actor_network.in_keys)
        with self._params("actor_network"):
            predicted = self.actor_network(inputs).get(self.tensor_keys.action)
        target = self.target(tensordict, predicted)
        loss = half_mean_squared_error(predicted, target)
        return TensorDict({"loss_policy": loss}, batch_size=[])
