"""A simulated KUKA LBR iiwa 7 R800 pushing a box: the thesis' ``kuka-push-box`` and
``kuka-park-box`` tasks (section 4.2), in MuJoCo, with scripted oracles.

See ``docs/kuka.md``.
"""

from __future__ import annotations

import inspect
from typing import Any

from torchrl_coach.envs.kuka.env import (
    ACTION_SCALE,
    CONTROL_DT,
    OBSERVATION_FIELDS,
    STATE_FIELDS,
    TASK_CONFIGS,
    KukaBoxEnv,
)
from torchrl_coach.envs.kuka.model import TASKS
from torchrl_coach.envs.kuka.oracles import (
    STRATEGIES,
    ParkBoxOracle,
    PushBoxOracle,
    SmoothParkBoxOracle,
    SmoothPushBoxOracle,
)


def _check_task(name: str) -> str:
    task = name.replace("_", "-")
    if task not in TASKS:
        raise ValueError(f"unknown KUKA task {name!r}; choose one of {list(TASKS)}.")
    return task


def _check_kwargs(kind: str, target: Any, kwargs: dict[str, Any]) -> None:
    """A clear TypeError for an unknown keyword (a typo would otherwise surface deep inside)."""
    params = inspect.signature(target).parameters
    accepted = [p for p, v in params.items() if v.kind is v.KEYWORD_ONLY or p != "self"]
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise TypeError(
            f"{kind} got unknown keyword argument(s) {unknown}; accepted: {sorted(accepted)}."
        )


def make_kuka_env(name: str, seed: int | None = None, **kwargs: Any) -> KukaBoxEnv:
    """The KUKA task ``name`` (``kuka-push-box`` or ``kuka-park-box``) as a TorchRL env.

    Keyword arguments are those of :class:`KukaBoxEnv` (``render_mode``,
    ``max_episode_steps``, ``disturbance``, ``action_scale``, ...).
    """
    task = _check_task(name)
    _check_kwargs("make_kuka_env", KukaBoxEnv.__init__, {"task": task, **kwargs})
    return KukaBoxEnv(task, seed=seed, **kwargs)


def make_kuka_oracle(
    name: str, strategy: str = "reactive", **kwargs: Any
) -> PushBoxOracle | ParkBoxOracle | SmoothPushBoxOracle | SmoothParkBoxOracle:
    """The scripted teacher of KUKA task ``name`` (``action_scale`` must match the env's).

    ``strategy``: ``"reactive"`` (the pusher-slider controllers :class:`PushBoxOracle` and
    :class:`ParkBoxOracle`) or ``"smooth"`` (:class:`SmoothPushBoxOracle`,
    :class:`SmoothParkBoxOracle`: the same plan with a person's few long moves).
    """
    task = _check_task(name)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy={strategy!r}: choose one of {sorted(STRATEGIES)}.")
    cls = STRATEGIES[strategy][task]
    _check_kwargs("make_kuka_oracle", cls.__init__, kwargs)
    return cls(**kwargs)


__all__ = [
    "ACTION_SCALE",
    "CONTROL_DT",
    "OBSERVATION_FIELDS",
    "STATE_FIELDS",
    "TASKS",
    "TASK_CONFIGS",
    "KukaBoxEnv",
    "ParkBoxOracle",
    "PushBoxOracle",
    "STRATEGIES",
    "SmoothParkBoxOracle",
    "SmoothPushBoxOracle",
    "make_kuka_env",
    "make_kuka_oracle",
]
