"""D-COACH and Batch Deep COACH (BD-COACH) as TorchRL components.

The pieces, each usable on its own in a training loop of your own:

* :func:`make_correction_buffer`: the corrections buffer of ``(s, a, h)``.
* :class:`HumanModelLoss`: trains the human model ``H(s, a)``.
* :class:`CorrectivePolicyLoss`: moves the policy towards ``clip(a + e h)``.
* :class:`TeacherTransform`: writes the teacher's feedback at every env step.
* :class:`CoachUpdater`: the D-COACH / BD-COACH update schedule.
* :class:`NoisyTeacher`, :class:`TeacherNoise`: a teacher that makes mistakes.
* :class:`InterventionPolicy`, :class:`HGDAggerUpdater`: HG-DAgger.
"""

# MuJoCo reads MUJOCO_GL once, when torchrl first imports it: importing gl_backend fills in
# a backend that can work here (GLFW needs a display) before anything below imports torchrl.
import torchrl_coach.gl_backend  # noqa: F401  # isort: skip

# tensordict asks importlib whether pandas exists every time a TensorDictModule
# writes its output (TensorDict.from_any); without pandas that is a file-system
# search of ~0.1 ms per call, several times per training step. Once pandas is
# imported the question is answered from sys.modules.
import pandas  # noqa: F401

from torchrl_coach.data.buffer import make_correction_buffer
from torchrl_coach.envs.transforms.teacher import TeacherTransform
from torchrl_coach.modules.models import make_human_model, make_policy
from torchrl_coach.objectives.corrective import CorrectivePolicyLoss, corrective_target
from torchrl_coach.objectives.human_model import HumanModelLoss
from torchrl_coach.teachers.noise import NoisyOracle, NoisyTeacher, TeacherNoise, with_noise
from torchrl_coach.teachers.simulated import Oracle, SimulatedTeacher, Teacher, feedback_probability
from torchrl_coach.trainers.hg_dagger import HGDAggerUpdater, InterventionPolicy
from torchrl_coach.trainers.updater import METHODS, CoachUpdater, check_method

__version__ = "0.1.0"

__all__ = [
    "METHODS",
    "CoachUpdater",
    "CorrectivePolicyLoss",
    "HGDAggerUpdater",
    "HumanModelLoss",
    "InterventionPolicy",
    "NoisyOracle",
    "NoisyTeacher",
    "Oracle",
    "SimulatedTeacher",
    "Teacher",
    "TeacherNoise",
    "TeacherTransform",
    "check_method",
    "corrective_target",
    "feedback_probability",
    "make_correction_buffer",
    "make_human_model",
    "make_policy",
    "with_noise",
]
