"""Teachers: whoever gives the corrective feedback ``h``.

A teacher looks at one time step (state ``s_t`` and executed action ``a_t``) and
answers, per action dimension, "more" (+1), "less" (-1) or nothing (0).

Two kinds of objects live here:

* :class:`Oracle`: a scripted expert that says which action it would take.
  It knows nothing about feedback.
* :class:`Teacher`: turns a step into feedback. :class:`SimulatedTeacher` is
  the synthesised teacher of the thesis (section 4.1.5): the sign of the
  difference between the oracle's action and the agent's, given only with a
  probability that decays with the training step. A person at a keyboard is
  another :class:`Teacher`.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_coach import settings

#: The thesis' feedback probability P_h = alpha * exp(-tau * t) (section 4.1.5, Table 4.1).
THESIS_ALPHA, THESIS_TAU = 0.9, 1.5e-5
#: The per-dimension threshold under which no correction is given; the thesis does not state
#: one, and 0.1 reproduces its feedback counts.
DEFAULT_EPSILON = 0.1


class Oracle(abc.ABC):
    """A scripted expert policy: the action it would take at a step.

    Subclasses read whatever they need from the step's tensordict (usually the
    full simulator state that environments write at ``"state"``, which is
    richer than the learner's ``"observation"``).
    """

    @abc.abstractmethod
    def action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Returns the oracle's action, shaped like ``tensordict["action"]``."""

    def reset(self, mask: torch.Tensor | None = None) -> None:  # noqa: B027 - optional hook
        """Called when an episode starts (``mask`` selects batch elements)."""


def feedback_probability(step: torch.Tensor | int, alpha: float, tau: float) -> torch.Tensor:
    """The thesis' schedule ``P_h = alpha * exp(-tau * t)``."""
    return alpha * torch.exp(-tau * torch.as_tensor(step, dtype=torch.float64))


class Teacher(abc.ABC):
    """Gives feedback ``h`` in ``{-1, 0, 1}`` per action dimension.

    Keeps the statistics every experiment reports: how many steps it has seen
    and at how many it gave a correction (a non-zero ``h``).

    Subclasses implement :meth:`_feedback`; callers use ``teacher(tensordict)``.
    """

    action_key: NestedKey = "action"

    def __init__(self) -> None:
        self.steps_seen = 0
        self.corrected_steps = 0

    @abc.abstractmethod
    def _feedback(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Feedback for the step(s) in ``tensordict``, shaped like the action."""

    def __call__(self, tensordict: TensorDictBase) -> torch.Tensor:
        action = tensordict.get(self.action_key, None)
        if action is None:
            raise KeyError(
                f"{type(self).__name__} judges the action at {self.action_key!r}, which this "
                f"step does not hold (it holds {sorted(map(str, tensordict.keys(True, True)))}). "
                "A TeacherTransform sees the action under the base env's name: place it "
                "before any transform that renames the action."
            )
        h = self._feedback(tensordict).to(action.dtype)
        if h.shape != action.shape:
            raise ValueError(
                f"{type(self).__name__} returned feedback of shape {tuple(h.shape)}, "
                f"the action has shape {tuple(action.shape)}."
            )
        n = max(1, tensordict.numel())
        self.steps_seen += n
        if not tensordict.batch_dims:  # one step: one op instead of four
            self.corrected_steps += int(bool(h.any()))
        else:
            self.corrected_steps += int((h != 0).reshape(n, -1).any(-1).sum())
        return h

    def reset(self, mask: torch.Tensor | None = None) -> None:  # noqa: B027 - optional hook
        """Called when an episode starts."""

    @property
    def feedback_rate(self) -> float:
        """Fraction of the steps seen so far that received a correction."""
        return self.corrected_steps / self.steps_seen if self.steps_seen else 0.0

    def state_dict(self) -> dict[str, Any]:
        return {"steps_seen": self.steps_seen, "corrected_steps": self.corrected_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.steps_seen = int(state["steps_seen"])
        self.corrected_steps = int(state["corrected_steps"])


class SimulatedTeacher(Teacher):
    """The synthesised teacher of the thesis (section 4.1.5).

    ``h = sign(a_oracle - a_agent)`` per action dimension, zero where
    ``|a_oracle - a_agent| <= epsilon``; the whole step's feedback is given
    only with probability ``P_h = alpha * exp(-tau * t)``, ``t`` being the
    global training step (the number of steps this teacher has seen).

    Args:
        oracle: the scripted expert.
        alpha: initial feedback probability, in ``[0, 1]`` (thesis: 0.9).
        tau: decay rate of the feedback probability, ``>= 0`` (thesis: 1.5e-5).
        epsilon: per-dimension threshold under which no correction is given
            (not given in the thesis; 0.1 reproduces its feedback counts).
        seed: seed of the teacher's own random stream. A sequence of seeds
            gives one independent stream per batch element (for batched envs,
            so that each run sees the same stream as when run alone).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach.teachers.simulated import Oracle, SimulatedTeacher
        >>> class Zero(Oracle):
        ...     def action(self, td):
        ...         return torch.zeros_like(td["action"])
        >>> teacher = SimulatedTeacher(Zero(), alpha=1.0, tau=0.0, epsilon=0.1, seed=0)
        >>> teacher(TensorDict(action=torch.tensor([0.5, -0.05, -0.3])))
        tensor([-1.,  0.,  1.])
    """

    def __init__(
        self,
        oracle: Oracle,
        *,
        alpha: float = THESIS_ALPHA,
        tau: float = THESIS_TAU,
        epsilon: float = DEFAULT_EPSILON,
        seed: int | Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        self.oracle = oracle
        self.alpha = settings.alpha(alpha)
        self.tau = settings.tau(tau)
        self.epsilon = settings.epsilon(epsilon)
        seeds = [seed] if seed is None or isinstance(seed, int) else list(seed)
        self._generators = []
        for s in seeds:
            g = torch.Generator()
            if s is None:
                g.seed()
            else:
                g.manual_seed(int(s))
            self._generators.append(g)
        # Global training step per stream (t in P_h); batched streams advance together.
        self.t = 0

    def probability(self, step: int | None = None) -> float:
        """``P_h`` at ``step`` (default: the current step)."""
        # math.exp: this runs at every environment step, a tensor op costs more.
        return self.alpha * math.exp(-self.tau * (self.t if step is None else step))

    def _draw(self, batch_shape: torch.Size) -> torch.Tensor:
        n = max(1, batch_shape.numel())
        if len(self._generators) == 1:
            u = torch.rand(n, generator=self._generators[0], dtype=torch.float64)
        elif len(self._generators) == n:
            u = torch.cat(
                [torch.rand(1, generator=g, dtype=torch.float64) for g in self._generators]
            )
        else:
            raise ValueError(
                f"SimulatedTeacher has {len(self._generators)} random streams but was asked "
                f"for feedback on a batch of {n} steps."
            )
        return u.reshape(batch_shape)

    def _feedback(self, tensordict: TensorDictBase) -> torch.Tensor:
        agent = tensordict.get(self.action_key)
        expert = self.oracle.action(tensordict).to(agent)
        diff = expert - agent
        give = self._draw(tensordict.batch_size) < self.probability()
        self.t += 1
        if not tensordict.batch_dims and not bool(give):
            # one step without feedback (most steps late in training): the same zeros as below
            return torch.zeros_like(diff)
        keep = (diff.abs() > self.epsilon) & give.unsqueeze(-1)
        return torch.where(keep, torch.sign(diff), torch.zeros_like(diff))

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self.oracle.reset(mask)

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["t"] = self.t
        state["generators"] = [g.get_state() for g in self._generators]
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.t = int(state["t"])
        if len(state["generators"]) != len(self._generators):
            raise ValueError(
                f"teacher state holds {len(state['generators'])} random streams, "
                f"this teacher has {len(self._generators)}."
            )
        for g, s in zip(self._generators, state["generators"]):
            g.set_state(s)
