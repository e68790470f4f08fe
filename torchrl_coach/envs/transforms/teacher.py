"""TeacherTransform: the teacher as part of the environment.

At every step the teacher looks at ``(s_t, a_t)`` and its feedback ``h_t`` is
written, like the reward, at ``("next", "feedback")``. Everything downstream
(collector, corrections buffer, updates, logging) then treats feedback as one
more entry of the data.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _get_reset

from torchrl_coach.teachers.simulated import Teacher


class TeacherTransform(Transform):
    """Asks a :class:`~torchrl_coach.teachers.simulated.Teacher` for feedback at every step.

    The feedback ``h_t`` on the action ``a_t`` taken in ``s_t`` is written at
    ``("next", feedback_key)``: a float tensor shaped like the action with
    values in ``{-1, 0, 1}``. At reset the entry is zero (no step, no
    feedback) and the teacher's :meth:`~torchrl_coach.teachers.simulated.Teacher.reset`
    hook is called. The entry is declared in the observation spec so that a
    transformed env still passes ``check_env_specs``.

    Args:
        teacher: who gives the feedback (a simulated oracle teacher, a person...).
        feedback_key: where to write ``h``. Defaults to ``"feedback"``; give
            :class:`~torchrl_coach.CoachUpdater` the same ``feedback_key``.
        action_key: the action the teacher judges, as the env this transform
            wraps names it. Defaults to ``"action"``. In a
            :class:`~torchrl.envs.transforms.Compose`, the teacher sees the
            action the base env receives (a transform's step reads the input
            as the env below it names it), so place this transform before a
            ``RenameTransform`` of the action.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_coach import SimulatedTeacher, TeacherTransform
        >>> from torchrl_coach.envs import make_env, make_oracle
        >>> teacher = SimulatedTeacher(make_oracle("plate-slide"), seed=0)
        >>> env = TransformedEnv(make_env("plate-slide", seed=0), TeacherTransform(teacher))
        >>> check_env_specs(env)
        >>> rollout = env.rollout(3)
        >>> rollout["next", "feedback"].shape
        torch.Size([3, 4])
        >>> teacher.steps_seen >= 3
        True
    """

    def __init__(
        self,
        teacher: Teacher,
        *,
        feedback_key: NestedKey = "feedback",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__(in_keys=[], out_keys=[feedback_key])
        self.teacher = teacher
        self.feedback_key = feedback_key
        self.action_key = action_key
        teacher.action_key = action_key

    def _feedback_spec(self, action_spec: TensorSpec) -> Bounded:
        return Bounded(
            -1.0,
            1.0,
            shape=action_spec.shape,
            dtype=action_spec.dtype,
            device=action_spec.device,
        )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        action_spec = self.parent.full_action_spec[self.action_key]
        observation_spec[self.feedback_key] = self._feedback_spec(action_spec)
        return observation_spec

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        # ``tensordict`` holds s_t and a_t: exactly what the teacher judges.
        next_tensordict.set(self.feedback_key, self.teacher(tensordict))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        reset_key = self.parent.reset_keys[0] if self.parent is not None else "_reset"
        mask = None
        if tensordict is not None and tensordict_reset.batch_dims:
            mask = _get_reset(reset_key, tensordict)
        self.teacher.reset(mask)
        action_spec = self.parent.full_action_spec[self.action_key]
        tensordict_reset.set(self.feedback_key, self._feedback_spec(action_spec).zero())
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Offline use (e.g. relabelling a stored rollout): judge every step.
        tensordict.set(("next", self.feedback_key), self.teacher(tensordict))
        return tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}(teacher={type(self.teacher).__name__}, key={self.feedback_key!r})"


def has_feedback(feedback: torch.Tensor) -> torch.Tensor:
    """True where a step carries a correction (any non-zero dimension)."""
    return (feedback != 0).any(-1)
