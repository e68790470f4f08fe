"""Which updates D-COACH, BD-COACH and COACH make at a time step (the thesis' schedule).

:func:`plan_step` answers for one run (bools) or for many at once (one entry per run),
so that :class:`~torchrl_coach.trainers.updater.CoachUpdater` and
:class:`~torchrl_coach.trainers.vectorized.VectorizedCoachUpdater` follow one schedule.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

METHODS = ("d_coach", "bd_coach", "coach")
Method = Literal["d_coach", "bd_coach", "coach"]


def check_method(method: str) -> str:
    """``"bd-coach"``/``"BD_COACH"`` -> ``"bd_coach"``; raises on anything else."""
    name = method.lower().replace("-", "_")
    if name not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}.")
    return name


@dataclass(frozen=True)
class StepPlan:
    """The updates of one time step, in the order they are made.

    Each field is a bool, or a bool tensor with one entry per run when
    planning several independent runs at once.
    """

    single_update: Any
    batch_before_append: Any
    append: Any
    batch_update: Any


def plan_step(
    method: str, t: int, corrected: Any, buffer_len: Any, batch_size: int, b: int
) -> StepPlan:
    """Which updates Algorithm 2 (COACH), 3 (D-COACH) or 4 (BD-COACH) makes at step ``t``.

    ``corrected`` says whether ``h_t != 0`` and ``buffer_len`` is the buffer's
    size before step ``t``; both may be tensors (one entry per run), and the
    plan is then made elementwise. Batch updates need a full mini-batch in the
    buffer.
    """
    scheduled = t % b == 0
    ready_after_append = (buffer_len + corrected) >= batch_size
    if method == "coach":
        # Algorithm 2: lines 7-11, the single update only; nothing is stored or replayed.
        return StepPlan(
            single_update=corrected,
            batch_before_append=corrected & False,
            append=corrected & False,
            batch_update=corrected & False,
        )
    if method == "bd_coach":
        # Algorithm 4: lines 7-12, then lines 13-18 on a correction or every b steps.
        return StepPlan(
            single_update=corrected,
            batch_before_append=corrected & False,
            append=corrected,
            batch_update=(corrected | scheduled) & ready_after_append,
        )
    # Algorithm 3: lines 7-13 (batch update before the append), then lines 14-16.
    return StepPlan(
        single_update=corrected,
        batch_before_append=corrected & (buffer_len >= batch_size),
        append=corrected,
        batch_update=scheduled & ready_after_append,
    )
