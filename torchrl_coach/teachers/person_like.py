"""A simulated teacher that corrects the way a person with a joystick does.

The thesis' person (section 5.2) taught push-box with about 7300 corrections in 66000 steps
(11 %) and park-box with about 3400 in 47000 (7 %). The oracle teacher of section 4.1.5 (a
correction wherever the agent is more than ``epsilon`` off the scripted controller, at
``P_h``) corrects about 70 % of the KUKA steps and follows every reversal of the reactive
controller. :class:`PersonLikeTeacher` keeps the scripted controller as the *strategy* (the
motion the person has in mind: behind the box on the line to the goal, then push; on park-box
around the pink box's corner) and changes how corrections are given, per action dimension:

* **only where the agent is clearly wrong**: a correction starts on a dimension only where
  the agent's action is more than ``onset_threshold`` off the strategy's;
* **at a human rate**: a clearly wrong dimension is noticed, and a correction started, with
  the thesis' probability ``P_h = alpha * exp(-tau * t)`` per step (``t`` the training step);
* **hysteresis**: a started correction is held (the stick stays pushed) for at least
  ``min_hold_steps`` steps, then for as long as the agent is still more than
  ``release_threshold`` off in that direction; it never flips sign while held, and a released
  dimension stays free for one step before the next correction starts (no chattering);
* **reaction delay** (optional): with ``delay_steps = d`` the decisions of step ``t`` judge
  the agent's action and the strategy's at step ``t - d`` (what the person reacts to), the
  correction being given at step ``t``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_coach import settings
from torchrl_coach.teachers.simulated import THESIS_ALPHA, THESIS_TAU, Oracle, Teacher

#: A person holds a joystick deflection for at least about 0.3 s: 6 control steps at 20 Hz (the
#: KUKA tasks); pass ``min_hold_steps`` for another control rate.
DEFAULT_MIN_HOLD_STEPS = 6


def _generators(seed: int | Sequence[int] | None) -> list[torch.Generator]:
    seeds = [seed] if seed is None or isinstance(seed, int) else list(seed)
    out = []
    for s in seeds:
        g = torch.Generator()
        if s is None:
            g.seed()
        else:
            g.manual_seed(int(s))
        out.append(g)
    return out


class PersonLikeTeacher(Teacher):
    """Person-like corrections around a scripted strategy (see the module docstring).

    Args:
        strategy: the scripted controller whose action the person has in mind.
        alpha, tau: ``P_h = alpha * exp(-tau * t)``, the probability per step that a clearly
            wrong dimension is noticed and a correction starts (thesis: 0.9, 1.5e-5).
        onset_threshold: a correction starts only where ``|a_strategy - a| >`` this.
        release_threshold: a held correction ends (after ``min_hold_steps``) once the agent
            is no more than this off in the corrected direction; ``<= onset_threshold``.
        min_hold_steps: the fewest steps a correction is held, ``>= 1``.
        delay_steps: reaction delay in steps, ``>= 0``.
        max_action: the strategy's action is scaled down (its direction kept) so that no
            component exceeds this, in ``(0, 1]``: the person has a moderate speed in mind.
        seed: seed of the teacher's random stream; a sequence gives one independent stream
            per batch element (for batched envs, each run sees its stream as when alone).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach.teachers import Oracle
        >>> class Zero(Oracle):
        ...     def action(self, td):
        ...         return torch.zeros_like(td["action"])
        >>> teacher = PersonLikeTeacher(Zero(), alpha=1.0, tau=0.0, onset_threshold=0.3,
        ...                             release_threshold=0.1, min_hold_steps=3, seed=0)
        >>> [teacher(TensorDict(action=torch.tensor(a))).tolist()
        ...  for a in ([0.5, 0.2], [0.0, 0.2], [0.0, 0.2], [0.0, 0.2])]
        [[-1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]]
    """

    def __init__(
        self,
        strategy: Oracle,
        *,
        alpha: float = THESIS_ALPHA,
        tau: float = THESIS_TAU,
        onset_threshold: float = 0.3,
        release_threshold: float = 0.1,
        min_hold_steps: int = DEFAULT_MIN_HOLD_STEPS,
        delay_steps: int = 0,
        max_action: float = 1.0,
        seed: int | Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        self.oracle = strategy
        self.alpha = settings.alpha(alpha)
        self.tau = settings.tau(tau)
        self.onset_threshold = settings.epsilon(onset_threshold, "onset_threshold")
        self.release_threshold = settings.epsilon(release_threshold, "release_threshold")
        if self.release_threshold > self.onset_threshold:
            raise ValueError(
                f"release_threshold={release_threshold!r}: must be <= onset_threshold "
                f"({onset_threshold!r}), or a correction could end where it would start again."
            )
        self.min_hold_steps = settings.integer(min_hold_steps, "min_hold_steps", 1)
        self.delay_steps = settings.integer(delay_steps, "delay_steps", 0)
        self.max_action = settings.positive(max_action, "max_action")
        if self.max_action > 1.0:
            raise ValueError(f"max_action={max_action!r}: must lie in (0, 1] (the action box).")
        self._generators = _generators(seed)
        self.t = 0
        # Per stream and action dimension: the held sign (0: free), the steps it has been
        # given, and the last ``delay_steps`` comparisons (oldest first) with their validity.
        self.sign: torch.Tensor | None = None
        self.held: torch.Tensor | None = None
        self.history: torch.Tensor | None = None
        self.history_valid: torch.Tensor | None = None

    # -- the rate ---------------------------------------------------------------------------
    def probability(self, step: int | None = None) -> float:
        """``P_h`` at ``step`` (default: the current step)."""
        return self.alpha * math.exp(-self.tau * (self.t if step is None else step))

    def _draw(self, n: int, dims: int) -> torch.Tensor:
        if len(self._generators) == 1:
            return torch.rand(n, dims, generator=self._generators[0], dtype=torch.float64)
        if len(self._generators) != n:
            raise ValueError(
                f"PersonLikeTeacher has {len(self._generators)} random streams but was asked "
                f"for feedback on a batch of {n} steps."
            )
        return torch.cat(
            [torch.rand(1, dims, generator=g, dtype=torch.float64) for g in self._generators]
        )

    # -- the state machine ------------------------------------------------------------------
    def _ensure_state(self, n: int, dims: int) -> None:
        if self.sign is None or self.sign.shape != (n, dims):
            self.sign = torch.zeros(n, dims, dtype=torch.int8)
            self.held = torch.zeros(n, dims, dtype=torch.int64)
            self.history = torch.zeros(self.delay_steps, n, dims, dtype=torch.float64)
            self.history_valid = torch.zeros(self.delay_steps, n, dtype=torch.bool)

    def _judged(self, diff: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The comparison the person reacts to now, and where there is one (delay)."""
        if not self.delay_steps:
            return diff, torch.ones(diff.shape[0], dtype=torch.bool)
        judged, valid = self.history[0].clone(), self.history_valid[0].clone()
        self.history = torch.cat([self.history[1:], diff.unsqueeze(0)])
        self.history_valid = torch.cat(
            [self.history_valid[1:], torch.ones(1, diff.shape[0], dtype=torch.bool)]
        )
        return judged, valid

    def _feedback(self, tensordict: TensorDictBase) -> torch.Tensor:
        agent = tensordict.get(self.action_key)
        strategy = self.oracle.action(tensordict).to(agent)
        # Why slower than the scripted controller's full speed: a target a + e h at the edge of
        # the action box drives the tanh output into saturation, where a later correction barely
        # moves it (one update changed a saturated output by 0.001, an unsaturated one by 0.06).
        peak = strategy.abs().amax(-1, keepdim=True)
        strategy = strategy * (self.max_action / peak.clamp_min(self.max_action))
        dims = agent.shape[-1]
        diff = (strategy - agent).reshape(-1, dims).to(torch.float64)
        n = diff.shape[0]
        self._ensure_state(n, dims)
        judged, valid = self._judged(diff)
        valid = valid.unsqueeze(-1)
        u = self._draw(n, dims)
        p = self.probability()
        self.t += 1

        sign = self.sign.to(torch.float64)
        holding = self.sign != 0
        still_off = (sign * judged > self.release_threshold) & valid
        keep = holding & ((self.held < self.min_hold_steps) | still_off)
        # a dimension released this step stays free for this step: no flip from +1 to -1
        onset = ~holding & valid & (judged.abs() > self.onset_threshold) & (u < p)
        new_sign = torch.where(keep, self.sign, torch.zeros_like(self.sign))
        new_sign = torch.where(onset, torch.sign(judged).to(torch.int8), new_sign)
        self.held = torch.where(new_sign != 0, self.held + 1, torch.zeros_like(self.held))
        self.held = torch.where(onset, torch.ones_like(self.held), self.held)
        self.sign = new_sign
        return new_sign.to(agent.dtype).reshape(agent.shape)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """A new episode: held corrections end, the delay line empties (where ``mask``)."""
        self.oracle.reset(mask)
        if self.sign is None:
            return
        rows = (
            torch.ones(self.sign.shape[0], dtype=torch.bool)
            if mask is None
            else mask.reshape(-1).to(torch.bool)
        )
        if rows.numel() != self.sign.shape[0]:
            raise ValueError(
                f"reset mask selects among {rows.numel()} streams, the teacher holds "
                f"{self.sign.shape[0]}."
            )
        self.sign[rows] = 0
        self.held[rows] = 0
        self.history_valid[:, rows] = False

    # -- checkpoints ------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["t"] = self.t
        state["generators"] = [g.get_state() for g in self._generators]
        state["hysteresis"] = (
            None
            if self.sign is None
            else {
                "sign": self.sign.clone(),
                "held": self.held.clone(),
                "history": self.history.clone(),
                "history_valid": self.history_valid.clone(),
            }
        )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        if len(state["generators"]) != len(self._generators):
            raise ValueError(
                f"teacher state holds {len(state['generators'])} random streams, "
                f"this teacher has {len(self._generators)}."
            )
        hysteresis = state.get("hysteresis", "missing")
        if hysteresis == "missing":
            raise ValueError(
                "teacher state has no 'hysteresis' entry: it was not saved by a "
                "PersonLikeTeacher (teacher.kind differs from the run's)."
            )
        if hysteresis is not None:
            sign, history = hysteresis["sign"], hysteresis["history"]
            if history.shape[0] != self.delay_steps:
                raise ValueError(
                    f"teacher state holds a reaction delay of {history.shape[0]} steps, this "
                    f"teacher has teacher.delay_steps={self.delay_steps}."
                )
            if not (sign.abs() <= 1).all() or (hysteresis["held"] < 0).any():
                raise ValueError("teacher state holds an invalid hysteresis state.")
            self.sign = sign.to(torch.int8).clone()
            self.held = hysteresis["held"].to(torch.int64).clone()
            self.history = history.to(torch.float64).clone()
            self.history_valid = hysteresis["history_valid"].to(torch.bool).clone()
        else:
            self.sign = self.held = self.history = self.history_valid = None
        self.t = int(state["t"])
        for g, s in zip(self._generators, state["generators"]):
            g.set_state(s)


__all__ = ["DEFAULT_MIN_HOLD_STEPS", "PersonLikeTeacher"]
