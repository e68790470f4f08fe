"""Teachers: the scripted oracles' interface and the simulated teacher.

The keyboard and gamepad teachers (:mod:`torchrl_coach.teachers.human`) need pygame
and are imported from their module.
"""

from torchrl_coach.teachers.simulated import (
    Oracle,
    SimulatedTeacher,
    Teacher,
    feedback_probability,
)

__all__ = ["Oracle", "SimulatedTeacher", "Teacher", "feedback_probability"]
