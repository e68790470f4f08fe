"""``teacher=person`` on the KUKA tasks: a :class:`~torchrl_coach.teachers.person_like.PersonLikeTeacher`
whose strategy is the task's scripted controller (:mod:`torchrl_coach.envs.kuka.oracles`: behind
the box on the line to the goal, then push; on park-box around the pink box's corner), built
from a training config (``configs/teacher/person.yaml``). See docs/kuka.md.
"""

from __future__ import annotations

from omegaconf import DictConfig

from torchrl_coach import settings
from torchrl_coach.teachers.person_like import PersonLikeTeacher

# --- from a recipe's config ----------------------------------------------------------------
PERSON_KEYS = (
    "alpha",
    "tau",
    "onset_threshold",
    "release_threshold",
    "min_hold_steps",
    "delay_steps",
    "max_action",
)


def person_teacher_problems(cfg: DictConfig) -> list[str]:
    """What is wrong with ``teacher.*`` of ``teacher=person`` (one line per setting)."""
    from torchrl_coach.envs import task_family

    problems: list[str] = []
    try:
        family = task_family(cfg.env.name)
    except ValueError:
        return problems  # the task's own check names it
    if family != "kuka":
        problems.append(
            f"teacher=person follows the KUKA tasks' strategies; env={cfg.env.name!r} is a "
            "Meta-World task (use teacher=simulated)."
        )
    t = cfg.teacher
    missing = [k for k in PERSON_KEYS if k not in t]
    if missing:
        problems.append(f"teacher=person needs teacher.{', teacher.'.join(missing)}.")
        return problems
    for key, check in (
        ("alpha", settings.alpha),
        ("tau", settings.tau),
        ("onset_threshold", settings.epsilon),
        ("release_threshold", settings.epsilon),
    ):
        try:
            check(t[key], f"teacher.{key}")
        except ValueError as err:
            problems.append(str(err))
    try:
        if not 0.0 < settings.number(t.max_action, "teacher.max_action") <= 1.0:
            problems.append(f"teacher.max_action={t.max_action!r}: must lie in (0, 1].")
    except ValueError as err:
        problems.append(str(err))
    for key, low in (("min_hold_steps", 1), ("delay_steps", 0)):
        try:
            settings.integer(t[key], f"teacher.{key}", low)
        except ValueError as err:
            problems.append(str(err))
    if not problems and float(t.release_threshold) > float(t.onset_threshold):
        problems.append(
            f"teacher.release_threshold={t.release_threshold!r}: must be <= "
            f"teacher.onset_threshold ({t.onset_threshold!r})."
        )
    return problems


def make_person_teacher(cfg: DictConfig, seed: int | list[int]) -> PersonLikeTeacher:
    """``teacher=person`` of a training config: the task's strategy, the config's settings."""
    from torchrl_coach.envs import make_oracle

    problems = person_teacher_problems(cfg)
    if problems:
        raise ValueError("invalid configuration:\n  - " + "\n  - ".join(problems))
    t = cfg.teacher
    return PersonLikeTeacher(
        make_oracle(cfg.env.name, strategy=cfg.env.get("strategy")),
        alpha=float(t.alpha),
        tau=float(t.tau),
        onset_threshold=float(t.onset_threshold),
        release_threshold=float(t.release_threshold),
        min_hold_steps=int(t.min_hold_steps),
        delay_steps=int(t.delay_steps),
        max_action=float(t.max_action),
        seed=seed,
    )


__all__ = ["PERSON_KEYS", "make_person_teacher", "person_teacher_problems"]
