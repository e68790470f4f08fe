"""The two networks of BD-COACH, with the sizes of the thesis (Table 4.1)."""

from __future__ import annotations

from collections.abc import Sequence

from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

POLICY_CELLS = (256, 128)
HUMAN_MODEL_CELLS = (512, 512)


def make_policy(
    observation_dim: int,
    action_dim: int,
    *,
    num_cells: Sequence[int] = POLICY_CELLS,
    activation_class: type[nn.Module] = nn.Tanh,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> TensorDictModule:
    """The deterministic policy ``pi(s)``: an MLP with tanh hidden layers and a tanh output
    (``activate_last_layer``).

    The output lies in ``[-1, 1]``, the action range of every environment here.
    """
    mlp = MLP(
        in_features=observation_dim,
        out_features=action_dim,
        num_cells=list(num_cells),
        activation_class=activation_class,
        activate_last_layer=True,
    )
    return TensorDictModule(mlp, [observation_key], [action_key])


def make_human_model(
    observation_dim: int,
    action_dim: int,
    *,
    num_cells: Sequence[int] = HUMAN_MODEL_CELLS,
    activation_class: type[nn.Module] = nn.Tanh,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    predicted_feedback_key: NestedKey = "predicted_feedback",
) -> TensorDictModule:
    """The human model ``H(s, a)``: predicted feedback per action dimension, in ``[-1, 1]``."""
    mlp = MLP(
        in_features=observation_dim + action_dim,
        out_features=action_dim,
        num_cells=list(num_cells),
        activation_class=activation_class,
        activate_last_layer=True,
    )
    # torchrl's MLP concatenates its inputs (state, action) along the last dim.
    return TensorDictModule(mlp, [observation_key, action_key], [predicted_feedback_key])


def plain_network(
    module: TensorDictModule | None, in_keys: Sequence[NestedKey]
) -> nn.Module | None:
    """The network inside ``module`` where it is a plain ``TensorDictModule`` reading
    exactly ``in_keys`` (in this order) and writing one entry; else ``None``.

    Such a network can be called on the tensors themselves, which hot loops do to
    skip the tensordict plumbing of each call (key look-ups, an output tensordict).
    """
    if type(module) is not TensorDictModule or len(module.out_keys) != 1:
        return None
    if list(module.in_keys) != list(in_keys):
        return None
    return module.module
