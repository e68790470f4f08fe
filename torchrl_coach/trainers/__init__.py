"""The update schedules: Algorithms 2-4 (:class:`CoachUpdater`), DAgger, and many runs at once.

:mod:`torchrl_coach.trainers.vectorized` (many seeds) and
:mod:`torchrl_coach.trainers.dagger` are imported from their modules.
"""

from torchrl_coach.trainers.updater import METHODS, CoachUpdater, check_method

__all__ = ["METHODS", "CoachUpdater", "check_method"]
