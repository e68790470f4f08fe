"""Environments of the thesis and their scripted oracles, by name.

``make_env(name, ...)`` and ``make_oracle(name)`` accept the thesis' task
names (``plate-slide``, ``drawer-open``, ``button-press-topdown``,
``kuka-push-box``, ``kuka-park-box``), with ``_`` for ``-`` and Meta-World's
``-v2``/``-v3`` suffixes.
"""

from __future__ import annotations

from typing import Any

from torchrl.envs import EnvBase

from torchrl_coach.envs.metaworld import (
    METAWORLD_TASKS,
    MetaWorldEnv,
    MetaWorldOracle,
    canonical_task,
)
from torchrl_coach.envs.metaworld_batch import MetaWorldBatchEnv
from torchrl_coach.envs.transforms import TeacherTransform
from torchrl_coach.teachers.simulated import Oracle

KUKA_TASKS = ("kuka-push-box", "kuka-park-box")
TASKS = tuple(METAWORLD_TASKS) + KUKA_TASKS
#: Action dimensions per task family (the envs check them at every step).
ACTION_DIMS = {"kuka": 2, "metaworld": 4}


def task_family(name: str) -> str:
    """``"metaworld"`` or ``"kuka"``; raises on an unknown name, listing the valid ones."""
    key = name.replace("_", "-")
    if key in KUKA_TASKS:
        return "kuka"
    try:
        canonical_task(key)
    except ValueError:
        raise ValueError(
            f"unknown task {name!r}; choose one of {list(TASKS)} "
            "('_' may stand for '-', Meta-World tasks accept a -v2/-v3 suffix)."
        ) from None
    return "metaworld"


def make_env(
    name: str,
    *,
    observation: str = "relative",
    seed: int | None = None,
    **kwargs: Any,
) -> EnvBase:
    """The environment ``name`` as a TorchRL env writing ``"observation"`` and ``"state"``."""
    if task_family(name) == "kuka":
        from torchrl_coach.envs.kuka import make_kuka_env

        return make_kuka_env(name.replace("_", "-"), seed=seed, **kwargs)
    return MetaWorldEnv(name, observation=observation, seed=seed, **kwargs)


def make_oracle(name: str, *, strategy: str | None = None, **kwargs: Any) -> Oracle:
    """The scripted expert of task ``name``, for :class:`~torchrl_coach.SimulatedTeacher`.

    ``strategy`` chooses among a KUKA task's scripted controllers (``"reactive"``, the
    default, or ``"smooth"``; :data:`~torchrl_coach.envs.kuka.oracles.STRATEGIES`); a
    Meta-World task has one, its scripted policy, and accepts ``None`` only.
    """
    if task_family(name) == "kuka":
        from torchrl_coach.envs.kuka import make_kuka_oracle

        return make_kuka_oracle(name.replace("_", "-"), strategy or "reactive", **kwargs)
    if strategy is not None:
        raise ValueError(
            f"strategy={strategy!r}: a Meta-World task has one scripted policy; strategies "
            "are for the KUKA tasks."
        )
    return MetaWorldOracle(name, **kwargs)


__all__ = [
    "ACTION_DIMS",
    "KUKA_TASKS",
    "METAWORLD_TASKS",
    "TASKS",
    "MetaWorldBatchEnv",
    "MetaWorldEnv",
    "MetaWorldOracle",
    "TeacherTransform",
    "make_env",
    "make_oracle",
    "task_family",
]
