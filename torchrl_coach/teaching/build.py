"""A teaching session from ``configs/teach.yaml``: checks, settings, the run and the session."""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict
from tensordict import TensorDictBase

from torchrl_coach import settings
from torchrl_coach.gl_backend import display_problems
from torchrl_coach.teaching.display import RENDER_QUALITIES
from torchrl_coach.teaching.script import load_script
from torchrl_coach.teaching.session import SessionSettings, TeachingSession
from torchrl_coach.teaching.snapshots import BUFFER_DIR, LIVE_PREFIX

HUMAN_TEACHERS = ("keyboard", "gamepad")


def validate_teach_config(cfg: DictConfig) -> None:
    """Raises ``ValueError`` naming each bad teaching setting, before anything is built."""
    from torchrl_coach.runs.experiment import config_problems

    problems = config_problems(cfg, min_eval_interval=0)
    checks = [
        (settings.choice, cfg.teacher.kind, "teacher", HUMAN_TEACHERS),
        (settings.positive, cfg.speed, "speed"),
        (settings.positive, cfg.checkpoint_every_s, "checkpoint_every_s"),
        (settings.integer, cfg.feedback_delay_steps, "feedback_delay_steps", 0),
        (settings.optional, settings.positive, cfg.max_wall_s, "max_wall_s"),
        (settings.boolean, cfg.view.show_scene, "view.show_scene"),
        (settings.layer_sizes, cfg.view.render_size, "view.render_size"),
    ]
    if cfg.teacher.kind == "gamepad":
        checks.append((settings.dead_zone, cfg.teacher.dead_zone, "teacher.dead_zone"))
    for check, *args in checks:
        try:
            check(*args)
        except ValueError as err:
            problems.append(str(err))
    if cfg.script is not None and not Path(cfg.script).is_file():
        problems.append(f"script={cfg.script}: no such file.")
    if not float(cfg.view.get("scale", 1.0)) > 0:
        problems.append(f"view.scale={cfg.view.scale}: must be > 0.")
    if cfg.view.get("quality", "full") not in RENDER_QUALITIES:
        problems.append(
            f"view.quality={cfg.view.quality!r}: choose one of {list(RENDER_QUALITIES)}."
        )
    problems += display_problems(bool(cfg.view.show_scene))
    if problems:
        raise ValueError("invalid teaching configuration:\n  - " + "\n  - ".join(problems))


def settings_from_config(cfg: DictConfig) -> SessionSettings:
    return SessionSettings(
        speed=float(cfg.speed),
        realtime=bool(cfg.realtime),
        checkpoint_every_s=float(cfg.checkpoint_every_s),
        feedback_delay_steps=int(cfg.feedback_delay_steps),
        eval_interval=int(cfg.eval_interval),
        eval_episodes=int(cfg.eval_episodes),
        max_steps=int(cfg.total_steps),
        max_wall_s=None if cfg.max_wall_s is None else float(cfg.max_wall_s),
        show_scene=bool(cfg.view.show_scene),
        scale=float(cfg.view.get("scale", 1.0)),
        quality=str(cfg.view.get("quality", "full")),
        screenshot=cfg.view.screenshot,
        title=f"torchrl_coach: teaching {cfg.env.name} with {cfg.method.name}",
    )


def build_session(
    cfg: DictConfig,
    run_dir: str | Path,
    *,
    loggers: list | None = None,
    event_script: Callable[[TeachingSession], None] | None = None,
    on_step: Callable[[TeachingSession, TensorDictBase, dict], None] | None = None,
    joystick_factory: Callable[[int], Any] | None = None,
) -> TeachingSession:
    """The person's teacher, the run (buffer on disk under ``run_dir``) and the session.

    With ``cfg.resume`` set, the session is restored from that folder's checkpoint
    (``run_dir`` should then be that folder).
    """
    from torchrl_coach.envs import ACTION_DIMS, task_family
    from torchrl_coach.runs.experiment import build_run
    from torchrl_coach.teachers.human import make_human_teacher

    validate_teach_config(cfg)
    run_dir = Path(run_dir)
    family = task_family(cfg.env.name)
    cfg = copy.deepcopy(cfg)
    with open_dict(cfg):
        if cfg.env.get("env_kwargs") is None:
            cfg.env.env_kwargs = {}
        if not cfg.view.show_scene:
            cfg.env.env_kwargs.pop("render_mode", None)
        elif family == "kuka":
            cfg.env.env_kwargs.render_size = list(cfg.view.render_size)
    options = OmegaConf.to_container(cfg.teacher, resolve=True)
    teacher = make_human_teacher(cfg.teacher.kind, family, ACTION_DIMS[family], options)
    live = run_dir / BUFFER_DIR / f"{LIVE_PREFIX}{os.getpid()}-{time.time_ns()}"
    run = build_run(cfg, teacher=teacher, scratch_dir=live)
    buttons = None
    if cfg.teacher.kind == "gamepad":
        buttons = {
            "pause": int(cfg.teacher.pause_button),
            "restart": int(cfg.teacher.restart_button),
        }
    if event_script is None and cfg.script is not None:
        event_script = load_script(cfg.script)
    session = TeachingSession(
        run,
        run_dir,
        settings_from_config(cfg),
        loggers=loggers,
        event_script=event_script,
        on_step=on_step,
        joystick_factory=joystick_factory,
        gamepad_buttons=buttons,
    )
    if cfg.resume is not None:
        session.restore()
    return session
