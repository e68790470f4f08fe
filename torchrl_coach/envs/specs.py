"""The spec layout every environment of this library shares."""

from __future__ import annotations

import torch
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase


def set_task_specs(
    env: EnvBase,
    *,
    observation_dim: int,
    state_dim: int,
    action_dim: int,
    batch_shape: tuple[int, ...] = (),
) -> None:
    """Declares the keys of a task env: what the learner sees and what an oracle reads.

    ``"observation"`` (float32, the learner's input), ``"state"`` (float64, the
    full simulator state for scripted oracles), ``"success"``, a scalar
    ``"reward"``, ``"done"``/``"terminated"``/``"truncated"`` and a
    ``[-1, 1]`` action box; each with the leading ``batch_shape`` of an env that
    steps several simulations at once.
    """
    device = env.device
    b = tuple(batch_shape)
    env.observation_spec = Composite(
        observation=Unbounded((*b, observation_dim), dtype=torch.float32, device=device),
        state=Unbounded((*b, state_dim), dtype=torch.float64, device=device),
        success=Binary(1, shape=(*b, 1), dtype=torch.bool, device=device),
        shape=b,
        device=device,
    )
    env.action_spec = Bounded(-1.0, 1.0, (*b, action_dim), dtype=torch.float32, device=device)
    env.reward_spec = Unbounded((*b, 1), dtype=torch.float32, device=device)
    env.full_done_spec = Composite(
        done=Binary(1, shape=(*b, 1), dtype=torch.bool, device=device),
        terminated=Binary(1, shape=(*b, 1), dtype=torch.bool, device=device),
        truncated=Binary(1, shape=(*b, 1), dtype=torch.bool, device=device),
        shape=b,
        device=device,
    )
