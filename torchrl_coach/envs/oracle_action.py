"""How a scripted oracle's action is compared with the agent's: ``teacher.oracle_action``.

The simulated teacher of the thesis (section 4.1.5) gives ``h = sign(a_teacher - a_agent)``.
Meta-World's scripted policies command far beyond the action bounds (their position
controllers multiply an error by a large gain), while the agent's actions lie in
``[-1, 1]``. What is compared therefore matters:

* ``raw`` (default, the thesis' formula read literally): the oracle's action as it is. A policy
  saturated at a bound keeps being corrected towards the oracle's beyond-the-bound command, so
  the feedback rate follows ``P_h`` all through training (Annex B) and a 75000-step training
  collects about 30000 corrections (section 4.1.1: K = 30000 is 100 % of them).
* ``clipped``: the oracle's action clipped to ``[-1, 1]`` per dimension, what the agent could
  execute. A saturated policy then matches the oracle within ``epsilon`` and the teacher falls
  silent (about 9000 corrections on plate-slide): another experiment than the thesis'.
* ``normalized``: the oracle's action divided by its largest absolute component when that
  exceeds 1, so it lies in the bounds and keeps its direction.
"""

from __future__ import annotations

import numpy as np

#: The allowed values of ``teacher.oracle_action``, the default first.
ORACLE_ACTIONS = ("raw", "clipped", "normalized")


def check_oracle_action(mode: str) -> str:
    """``mode`` if it is one of :data:`ORACLE_ACTIONS`; raises ``ValueError`` naming them."""
    if mode not in ORACLE_ACTIONS:
        raise ValueError(
            f"teacher.oracle_action={mode!r}: choose one of {list(ORACLE_ACTIONS)} "
            "(raw: the oracle's action as it is, the thesis' teacher; clipped: clipped to "
            "[-1, 1]; normalized: divided by its largest absolute component when that exceeds 1)."
        )
    return mode


def shape_oracle_action(actions: np.ndarray, mode: str) -> np.ndarray:
    """The oracle's ``actions`` (``(..., action_dim)``, bounds ``[-1, 1]``) as ``mode`` compares them."""
    if mode == "raw":
        return actions
    if mode == "clipped":
        return np.clip(actions, -1.0, 1.0)
    if mode == "normalized":
        largest = np.abs(actions).max(axis=-1, keepdims=True)
        return actions / np.maximum(largest, 1.0)
    check_oracle_action(mode)
    raise AssertionError("unreachable")  # check_oracle_action raised
