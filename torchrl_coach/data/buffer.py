"""The corrections buffer: one entry per corrected time step."""

from __future__ import annotations

from pathlib import Path

import torch
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    RandomSampler,
    RoundRobinWriter,
    TensorDictReplayBuffer,
)

from torchrl_coach import settings

#: What a corrections buffer stores per entry, with CoachUpdater's default keys.
CORRECTION_KEYS = ("observation", "action", "feedback")


def make_correction_buffer(
    capacity: int,
    *,
    batch_size: int = 20,
    scratch_dir: str | Path | None = None,
    device: str | torch.device = "cpu",
) -> TensorDictReplayBuffer:
    """A TorchRL replay buffer of corrections ``(s, a, h)``.

    Each entry holds ``"observation"`` (``s_t``), ``"action"`` (the executed
    ``a_t``) and ``"feedback"`` (``h_t``), or the keys a
    :class:`~torchrl_coach.CoachUpdater` was given. D-COACH and BD-COACH share it:
    D-COACH's stored target is derived as ``clip(a + e * h)`` when sampled
    (see :func:`~torchrl_coach.objectives.corrective.corrective_target`).

    Args:
        capacity: ``K``, the number of corrections kept; once full the oldest
            is overwritten first (first-in-first-out, TorchRL's round-robin writer).
        batch_size: the sampling size of a mini-batch (thesis: 20); mini-batches
            are drawn uniformly, with replacement.
        scratch_dir: a folder for TorchRL's memory-mapped storage, so that the
            corrections survive the process (``buffer.dumps``/``loads`` save
            and restore its state). ``None`` keeps them in memory.
        device: where the storage lives.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach import make_correction_buffer
        >>> buffer = make_correction_buffer(3, batch_size=2)
        >>> for i in range(5):
        ...     _ = buffer.add(TensorDict(
        ...         observation=torch.full((6,), float(i)),
        ...         action=torch.zeros(4),
        ...         feedback=torch.ones(4),
        ...     ))
        >>> len(buffer), sorted(buffer[:]["observation"][:, 0].tolist())
        (3, [2.0, 3.0, 4.0])
        >>> buffer.sample()["feedback"].shape
        torch.Size([2, 4])
    """
    settings.buffer_size(capacity, settings.batch_size(batch_size), "capacity")
    if scratch_dir is None:
        storage = LazyTensorStorage(capacity, device=device)
    else:
        Path(scratch_dir).mkdir(parents=True, exist_ok=True)
        storage = LazyMemmapStorage(capacity, scratch_dir=str(scratch_dir), device=device)
    return TensorDictReplayBuffer(
        storage=storage,
        sampler=RandomSampler(),
        writer=RoundRobinWriter(),
        batch_size=batch_size,
    )
