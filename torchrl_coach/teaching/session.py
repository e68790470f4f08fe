"""A teaching session: a person corrects the robot live while D-COACH / BD-COACH learns.

The session owns a pygame window showing the MuJoCo offscreen render of the
scene with a heads-up display and the key map beside it. The person's input is
read by a :class:`~torchrl_coach.teachers.human.HumanTeacher`, the teacher of
the run's :class:`~torchrl_coach.TeacherTransform`, so buffer, updates and
logging are the very code of the simulated-teacher recipe.

Frame and step timing (one frame per environment step)::

    frame t on screen ......... wait until its deadline, reading events
    deadline: latch input  ->  h_t (what was held/tapped while frame t showed)
              env.step(a_t)   (the teacher transform writes h_t)
              show frame t+1  (right away: learning never delays the picture)
              CoachUpdater.step(step t)   while frame t+1 is on screen
              a_{t+1} = pi(s_{t+1})       with the updated policy (Algorithms 3/4)

Real-time pacing: frames are due on a grid of ``dt / speed`` seconds of wall
time (``dt`` is the env's control period, ``speed`` adjustable with ``-``/``=``),
so the average pace is real time whatever one frame costs. A frame stays up at
least half a period: when rendering plus learning cannot keep up, the session
runs slower than real time (the display shows the achieved speed) rather than
skipping frames or racing to catch up.

Updates run inline, after the next frame is shown, rather than in a worker
thread: the policy acting at ``t + 1`` has then absorbed the update of step
``t``, as the algorithms require, and no second thread competes with rendering
for the GIL and the cores. Measured on a 2-core CPU (KUKA, BD-COACH, corrections
on 3 steps in 4): updates took 10 ms median, 21 ms p95, 34 ms at most, within
the 50 ms frame; frames came every 50.0 ms (median, p95 54 ms).

Reaction delay: a person presses a few hundred milliseconds after seeing what
deserved the correction. With ``feedback_delay_steps = N`` the input latched at
frame ``t`` is attributed to step ``t - N`` (the updater sees each step ``N``
steps late). At an episode's end its final frame stays on screen for ``N``
more frame periods, whose input goes to the last ``N`` steps; input during the
first ``N`` frames of an episode answers frames before it and is dropped. The
default ``N = 0`` is the thesis' scheme (the correction belongs to the step on
screen), which suits held corrections at 20 Hz or a slowed-down ``speed``.

Nothing a person gave is lost: the corrections buffer is TorchRL's
memory-mapped storage under the run folder; every ``checkpoint_every_s``
seconds, on quit, Ctrl-C and SIGTERM, the buffer is dumped to a fresh snapshot
folder (``buffer.dumps``) and then the checkpoint (networks, optimizers,
counters, teacher statistics, the snapshot's name) is written atomically (a
temporary file renamed over the old one). A snapshot is deleted only after a
newer checkpoint names another, so after a SIGKILL at any moment the last
checkpoint and its snapshot are intact.
"""

from __future__ import annotations

import copy
import math
import os
import shutil
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np  # noqa: E402
import pygame  # noqa: E402
import torch  # noqa: E402
from omegaconf import DictConfig, OmegaConf, open_dict  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402
from torchrl.envs.utils import step_mdp  # noqa: E402

from torchrl_coach import settings  # noqa: E402
from torchrl_coach.gl_backend import display_problems  # noqa: E402
from torchrl_coach.runs.checkpoint import (  # noqa: E402
    CheckpointError,
    check_buffer_snapshot,
    load_checkpoint,
    save_checkpoint,
)
from torchrl_coach.runs.experiment import Run  # noqa: E402
from torchrl_coach.runs.tracking import log_metrics  # noqa: E402
from torchrl_coach.teachers.human import GamepadTeacher, HumanTeacher, KeyboardTeacher  # noqa: E402
from torchrl_coach.teaching.display import (  # noqa: E402
    PLACEHOLDER_SIZE,
    RENDER_QUALITIES,
    TeachingWindow,
    apply_render_quality,
    slow_render_hint,
)

CHECKPOINT_NAME = "checkpoint.pt"
BUFFER_DIR = "buffer"
#: The live memory-mapped storage of one process: ``buffer/live-<pid>-<time>``. Each process
#: gets its own (TorchRL will not load a snapshot over existing files); stale ones are
#: removed once a resume has succeeded.
LIVE_PREFIX = "live-"
SNAPSHOT_PREFIX = "snapshot-"
#: Marks a checkpoint as a teaching session's (a training run's is refused on resume).
SESSION_KIND = "teaching-session"
SPEED_STEP = 1.25
#: The shortest time a frame stays on screen, as a fraction of the period.
MIN_SHOW = 0.5
SPEED_RANGE = (0.05, 8.0)  # what the - and = keys can reach

#: The session's own keys (never correction keys).
CONTROL_KEYS: dict[str, tuple[str, ...]] = {
    "pause": ("SPACE",),
    "restart": ("BACKSPACE",),
    "quit": ("ESCAPE",),
    "slower": ("MINUS", "KP_MINUS"),
    "faster": ("EQUALS", "PLUS", "KP_PLUS"),
}
CONTROL_HELP = (
    "space: pause / resume",
    "backspace: restart the episode",
    "esc (or close): save and quit",
    "- / =: slower / faster",
)


def control_period(env: EnvBase) -> float:
    """The wall-clock length of one env step at speed 1: the env's control period [s]."""
    for obj in (env, getattr(env, "_env", None)):
        dt = getattr(obj, "dt", None)
        if isinstance(dt, (int, float)) and dt > 0:
            return float(dt)
    dt = getattr(sys.modules.get(type(env).__module__), "CONTROL_DT", None)
    if isinstance(dt, (int, float)) and dt > 0:
        return float(dt)
    raise ValueError(f"cannot tell the control period of {type(env).__name__}; pass dt.")


@dataclass
class SessionSettings:
    """How a session runs (the recipe fills it from ``configs/teach.yaml``).

    Args:
        dt: seconds of simulated time per env step (default: the env's).
        speed: wall-clock pacing factor; a frame shows ``dt / speed`` seconds.
        realtime: False runs as fast as possible (tests, scripted sessions).
        checkpoint_every_s: seconds between checkpoints (wall clock).
        feedback_delay_steps: ``N``, the steps between the frame a press answers
            and the frame on screen when it lands (see the module docstring).
        eval_interval: training episodes between evaluations (the thesis: 5;
            0: never).
        eval_episodes: episodes per evaluation, run in the window without
            corrections.
        max_steps: the session ends after this many training steps in all
            (resumed ones included); ``None``: only when the person quits.
        max_wall_s: the session ends after this many seconds of wall time
            (scripted sessions; ``None``: no limit).
        show_scene: False skips the render (a grey box instead; tests only).
        scale: the scene is shown at its render size times this (a small render,
            cheap in software, shown large).
        quality: ``full``, ``fast`` (no multisampling, no shadows) or ``auto``
            (``full`` with a GPU, else ``fast``), see
            :func:`~torchrl_coach.teaching.display.apply_render_quality`.
        screenshot: a PNG path where the window is saved when the session ends.
        title: the window's title.
    """

    dt: float | None = None
    speed: float = 1.0
    realtime: bool = True
    checkpoint_every_s: float = 30.0
    feedback_delay_steps: int = 0
    eval_interval: int = 5
    eval_episodes: int = 1
    max_steps: int | None = None
    max_wall_s: float | None = None
    show_scene: bool = True
    scale: float = 1.0
    quality: str = "full"
    screenshot: str | None = None
    title: str = "torchrl_coach: teaching"

    def __post_init__(self) -> None:
        settings.positive(self.speed, "speed")
        settings.positive(self.checkpoint_every_s, "checkpoint_every_s")
        settings.integer(self.feedback_delay_steps, "feedback_delay_steps", 0)
        settings.integer(self.eval_interval, "eval_interval", 0)
        settings.integer(self.eval_episodes, "eval_episodes", 1)


class ScriptedEvents:
    """Posts pygame events when the frame of a given training step is shown.

    ``ScriptedEvents({3: [keydown], 6: [keyup]})`` presses as the frame of step
    3 appears and releases during the frame of step 6; the feedback of steps 3
    to 6 then carries the key. For tests and demos: pass it as the session's
    ``event_script``.
    """

    def __init__(self, events: Mapping[int, Iterable[pygame.event.Event]]) -> None:
        self.events = {int(k): list(v) for k, v in events.items()}
        self._posted: set[int] = set()

    def __call__(self, session: TeachingSession) -> None:
        if session.mode != "train" or session.final_frame or session.step in self._posted:
            return
        self._posted.add(session.step)
        for event in self.events.get(session.step, ()):
            pygame.event.post(event)


@dataclass
class SessionState:
    """The session's counters (checkpointed with the networks)."""

    step: int = 0  # training steps taken (all sessions of this run)
    episodes: int = 0  # training episodes ended (success, time-out or restart)
    successes: int = 0
    evaluations: int = 0
    last_eval_success: float | None = None
    taught_s: float = 0.0  # wall time spent teaching, pauses excluded
    resumes: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)  # one row per episode


class TeachingSession:
    """The live loop: show, read the person, step, learn, checkpoint.

    Args:
        run: the run made by :func:`~torchrl_coach.runs.experiment.build_run` with a
            :class:`~torchrl_coach.teachers.human.HumanTeacher` and the buffer's
            ``scratch_dir`` under ``run_dir/buffer/``; its envs must render
            (``render_mode="rgb_array"``) unless ``settings.show_scene`` is False.
        run_dir: where checkpoints, buffer snapshots and logs go.
        settings: pacing, checkpoints, evaluation, limits.
        loggers: TorchRL loggers for episode and evaluation metrics.
        event_script: called whenever a frame is shown (tests post events here).
        on_step: called after each training step's update with
            ``(session, transition, info)`` (the transition as the updater saw it).
        joystick_factory: opens a pad by device index (default
            ``pygame.joystick.Joystick``; tests pass a fake).
        gamepad_buttons: ``{"pause": i, "restart": j}`` buttons of the pad.
    """

    def __init__(
        self,
        run: Run,
        run_dir: str | Path,
        settings: SessionSettings | None = None,
        *,
        loggers: list | None = None,
        event_script: Callable[[TeachingSession], None] | None = None,
        on_step: Callable[[TeachingSession, TensorDictBase, dict], None] | None = None,
        joystick_factory: Callable[[int], Any] | None = None,
        gamepad_buttons: Mapping[str, int] | None = None,
    ) -> None:
        if not isinstance(run.teacher, HumanTeacher):
            raise TypeError(
                f"a teaching session needs a HumanTeacher, got {type(run.teacher).__name__}."
            )
        self.run = run
        self.teacher: HumanTeacher = run.teacher
        self.run_dir = Path(run_dir)
        self.settings = settings or SessionSettings()
        self.dt = self.settings.dt or control_period(run.env.base_env)
        self.speed = float(self.settings.speed)
        self.loggers = loggers or []
        self.event_script = event_script
        self.on_step = on_step
        self.joystick_factory = joystick_factory or pygame.joystick.Joystick
        self.gamepad_buttons = dict(gamepad_buttons or {"pause": 7, "restart": 6})
        self.meta = {
            **run.meta,
            "session": SESSION_KIND,
            "buffer_size": run.buffer.storage.max_size,
        }
        self.state = SessionState()

        self._controls = {
            pygame_key: action
            for action, names in CONTROL_KEYS.items()
            for name in names
            if (pygame_key := getattr(pygame, f"K_{name}", None)) is not None
        }
        if isinstance(self.teacher, KeyboardTeacher):
            clash = self.teacher.key_codes & set(self._controls)
            if clash:
                names = sorted(pygame.key.name(k) for k in clash)
                raise ValueError(f"keys {names} are both corrections and session controls.")

        # Live loop state.
        self.mode = "train"  # or "eval"
        #: True while an episode's final frame (no step of its own) is on screen.
        self.final_frame = False
        self.paused = False
        self.message = ""
        self._quit_reason: str | None = None
        self._restart = False
        self._td: TensorDictBase | None = None
        self._env: EnvBase = run.env
        self._episode_steps = 0
        self._episode_corrections = 0
        self._episode_success = False
        self._last_outcome = ""
        self._eval_left = 0
        self._eval_results: list[bool] = []
        self._pending: deque[TensorDictBase] = deque()
        self._last_h = torch.zeros(self.teacher.action_dim)
        self._deadline = 0.0
        self._joysticks: dict[int, Any] = {}
        self.window = TeachingWindow(self.settings.title, self.settings.scale)
        self.quality = self.settings.quality
        if self.settings.show_scene:  # before the envs' first render creates their renderers
            for env in (run.env.base_env, getattr(run.eval_env, "base_env", run.eval_env)):
                self.quality = apply_render_quality(env, self.settings.quality)
        self._snapshot_seq = 0
        self._last_checkpoint = time.monotonic()
        self._checkpoint_thread: threading.Thread | None = None
        self._checkpoint_error: BaseException | None = None
        self._wall_start = time.monotonic()
        self._last_tick: float | None = None
        self._in_update = False
        #: Passes of the wait loop spent paused (a test reads it).
        self.paused_passes = 0
        self._rate_window: deque[float] = deque(maxlen=40)
        #: Seconds spent per part of a frame, for the report (render, update...).
        self.timings: dict[str, list[float]] = {
            "render": [],
            "update": [],
            "frame": [],
            "checkpoint": [],  # the part of a save on the main thread (buffer dump, copies)
        }

    # ===================================================================== properties =====
    @property
    def step(self) -> int:
        """Training steps taken so far (the index of the step whose frame is on screen)."""
        return self.state.step

    @property
    def episode(self) -> int:
        """The number of the current training episode (1-based)."""
        return self.state.episodes + 1

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / CHECKPOINT_NAME

    # ======================================================================= the loop =====
    def run_loop(self) -> dict[str, Any]:
        """Runs until the person quits, a signal arrives or ``max_steps``; saves on the way out.

        Returns the session's counters and why it stopped.
        """
        self.open_window()
        previous = self._install_signal_handlers()
        try:
            self._start_episode()
            while self._quit_reason is None:
                if self.settings.max_steps is not None and self.step >= self.settings.max_steps:
                    self._quit_reason = "max_steps"
                    break
                self._wait_frame()
                if self._quit_reason is not None:
                    break
                if self._restart:
                    self._restart = False
                    self._end_episode(success=False, outcome="restarted")
                    self._start_episode()
                    continue
                self._advance()
                self._maybe_checkpoint()
        finally:
            self._restore_signal_handlers(previous)
            if self._in_update:
                # Stopped inside an update (a second Ctrl-C): networks, buffer and counters
                # may disagree, so the last checkpoint is kept rather than overwritten.
                print(f"interrupted during an update; {self.checkpoint_path} left as it was.")
            else:
                self.save(reason=self._quit_reason or "error")
            if self.settings.screenshot and self.window.is_open:
                self.screenshot(self.settings.screenshot)
            self.close()
        return {"reason": self._quit_reason, **self.summary()}

    def summary(self) -> dict[str, Any]:
        """Counters a report or a test reads."""
        return {
            "step": self.state.step,
            "episodes": self.state.episodes,
            "corrections": self.run.updater.counts["corrections"],
            "buffer": len(self.run.buffer),
            "teacher": self.teacher.state_dict(),
            "last_eval_success": self.state.last_eval_success,
        }

    # ----------------------------------------------------------------------- episodes ----
    def _start_episode(self) -> None:
        # Input during the frame that ended the last episode answers no step: dropped
        # (keys still held stay held and count from the new episode's first frame).
        self._pump()
        self.teacher.latch()
        self.final_frame = False
        if self._eval_left > 0:
            self.mode, self._env = "eval", self.run.eval_env
        else:
            self.mode, self._env = "train", self.run.env
        self._td = self._env.reset()
        self._episode_steps = 0
        self._episode_corrections = 0
        self._episode_success = False
        self._act()
        self._show_frame()

    def _end_episode(self, *, success: bool, outcome: str) -> None:
        if self.mode == "eval":
            self._eval_results.append(success)
            self._eval_left -= 1
            self._last_outcome = f"evaluation: {outcome}"
            if self._eval_left == 0:
                rate = sum(self._eval_results) / len(self._eval_results)
                self.state.last_eval_success = rate
                self.state.evaluations += 1
                log_metrics(
                    self.loggers,
                    {
                        "eval/success_rate": rate,
                        "eval/episode": self.state.episodes,
                        "eval/cumulative_corrections": self.run.updater.counts["corrections"],
                        "eval/buffer_size": len(self.run.buffer),
                        "eval/taught_s": self.state.taught_s,
                        **{f"eval/{k}": v for k, v in self.run.updater.pop_losses().items()},
                    },
                    self.state.step,
                )
            return
        self._flush_pending()
        self.state.episodes += 1
        self.state.successes += int(success)
        self._last_outcome = outcome
        row = {
            "episode": self.state.episodes,
            "step": self.state.step,
            "length": self._episode_steps,
            "success": success,
            "outcome": outcome,
            "corrections": self._episode_corrections,
        }
        self.state.history.append(row)
        log_metrics(
            self.loggers,
            {
                "episode/success": float(success),
                "episode/length": self._episode_steps,
                "episode/feedback_rate": 100.0
                * self._episode_corrections
                / max(1, self._episode_steps),
                "episode/index": self.state.episodes,
            },
            self.state.step,
        )
        interval = self.settings.eval_interval
        if interval and self.state.episodes % interval == 0:
            self._eval_left = self.settings.eval_episodes
            self._eval_results = []

    # ------------------------------------------------------------------------- a step ----
    @torch.no_grad()
    def _act(self) -> None:
        self._td = self.run.policy(self._td)

    def _advance(self) -> None:
        """Ends the frame on screen: latch, step, show the next frame, learn, act."""
        frame_start = time.perf_counter()
        now = self._now()
        if self._last_tick is not None:
            self.state.taught_s += now - self._last_tick
        self._last_tick = now
        # The feedback of this step; the teacher transform reads it during env.step. In an
        # evaluation the env has no teacher transform: the input is dropped.
        self._last_h = self.teacher.latch()
        td = self._env.step(self._td)
        done = bool(td["next", "done"].any())
        success = bool(td["next", "success"].any())
        self._episode_steps += 1
        if self.mode == "train":
            self.state.step += 1
        self._td = step_mdp(td)
        self._episode_success = success
        self.final_frame = done
        self._show_frame()  # the person sees s_{t+1} before any learning happens
        if self.mode == "train":
            self._learn(td)
        self.timings["frame"].append(time.perf_counter() - frame_start)
        if done:
            self._end_episode(success=success, outcome="success" if success else "time-out")
            self._start_episode()
        else:
            self._act()  # a_{t+1} from the policy that absorbed the update of step t

    def _learn(self, transition: TensorDictBase) -> None:
        """Hands a step to the updater (``N`` steps late with a reaction delay)."""
        n = self.settings.feedback_delay_steps
        if n == 0:
            self._update(transition)
            return
        h = transition["next", "feedback"].clone()
        self._pending.append(transition)
        if len(self._pending) > n:
            oldest = self._pending.popleft()
            oldest.set(("next", "feedback"), h)  # input at frame t answers frame t - N
            self._update(oldest)

    def _flush_pending(self) -> None:
        """End of an episode with a reaction delay: the final frame stays up ``N`` periods."""
        while self._pending:
            self._deadline = self._now() + self._period()
            self._draw()
            self._wait_frame()
            oldest = self._pending.popleft()
            h = self.teacher.latch().to(oldest["action"])
            self._last_h = h
            oldest.set(("next", "feedback"), h)
            self._update(oldest)

    def _update(self, transition: TensorDictBase) -> None:
        start = time.perf_counter()
        self._in_update = True
        info = self.run.updater.step(transition)
        self._in_update = False
        self.timings["update"].append(time.perf_counter() - start)
        self._episode_corrections += int(info["corrected"])
        if self.on_step is not None:
            self.on_step(self, transition, info)

    # ========================================================================= timing =====
    def _period(self) -> float:
        return self.dt / self.speed

    def _now(self) -> float:
        return time.monotonic()

    def _wait_frame(self) -> None:
        """Keeps the frame on screen until its deadline, reading events (pauses hold it)."""
        self._pump()
        while self._quit_reason is None and not self._restart:
            self._check_wall_limit()
            if self.paused or not self.teacher.connected:
                # Nothing steps: the frame stays, the display keeps refreshing.
                self.paused_passes += 1
                self._last_tick = None
                self._draw()
                if self.settings.realtime:
                    time.sleep(0.03)
                if self.event_script is not None:
                    self.event_script(self)
                self._pump()
                self._deadline = self._now() + self._period()
                continue
            if not self.settings.realtime:
                return
            remaining = self._deadline - self._now()
            if remaining <= 0:
                return
            time.sleep(min(remaining, 0.004))
            self._pump()

    def _check_wall_limit(self) -> None:
        limit = self.settings.max_wall_s
        if limit is not None and self._now() - self._wall_start >= limit:
            self._quit_reason = "max_wall_s"

    # ========================================================================= events =====
    def _pump(self) -> None:
        for event in pygame.event.get():
            self.handle_event(event)

    def handle_event(self, event: pygame.event.Event) -> None:
        """One pygame event: a session control, a hot-plug, or input for the teacher."""
        if event.type == pygame.QUIT:
            self._quit_reason = "quit"
        elif event.type == pygame.KEYDOWN and event.key in self._controls:
            self._control(self._controls[event.key])
        elif event.type == pygame.WINDOWFOCUSLOST:
            self.teacher.release_all()  # a key released outside the window stays "held"
        elif event.type == pygame.JOYDEVICEADDED:
            self._joystick_added(int(event.device_index))
        elif event.type == pygame.JOYDEVICEREMOVED:
            self._joystick_removed(int(event.instance_id))
        elif (
            event.type == pygame.JOYBUTTONDOWN
            and isinstance(self.teacher, GamepadTeacher)
            and getattr(event, "instance_id", None) == self.teacher.instance_id
            and event.button in self.gamepad_buttons.values()
        ):
            for action, button in self.gamepad_buttons.items():
                if event.button == button:
                    self._control(action)
        else:
            self.teacher.handle_event(event)

    def _control(self, action: str) -> None:
        if action == "pause":
            self.paused = not self.paused
        elif action == "restart":
            self._restart = True
        elif action == "quit":
            self._quit_reason = "quit"
        elif action in ("slower", "faster"):
            factor = SPEED_STEP if action == "faster" else 1.0 / SPEED_STEP
            self.speed = min(max(self.speed * factor, SPEED_RANGE[0]), SPEED_RANGE[1])

    def _joystick_added(self, device_index: int) -> None:
        if not isinstance(self.teacher, GamepadTeacher):
            return
        try:
            pad = self.joystick_factory(device_index)
            if hasattr(pad, "init"):
                pad.init()
            instance_id = int(pad.get_instance_id())
        except pygame.error as err:
            self.message = f"could not open gamepad {device_index}: {err}"
            return
        self._joysticks[instance_id] = pad  # a pad SDL no longer references stops reporting
        if not self.teacher.connected:
            self.teacher.connect(instance_id, str(pad.get_name()))
            self.message = f"gamepad connected: {self.teacher.name}"

    def _joystick_removed(self, instance_id: int) -> None:
        self._joysticks.pop(instance_id, None)
        if not isinstance(self.teacher, GamepadTeacher) or instance_id != self.teacher.instance_id:
            return
        self.teacher.disconnect()
        if self._joysticks:  # another pad is still plugged in: carry on with it
            other, pad = next(iter(self._joysticks.items()))
            self.teacher.connect(other, str(pad.get_name()))
            self.message = f"gamepad unplugged; now using {self.teacher.name}"
        else:
            self.message = "gamepad unplugged: paused, plug it back in to resume"

    # ======================================================================== signals =====
    def _install_signal_handlers(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        previous = {}

        def stop(signum: int, _frame: Any) -> None:
            if self._quit_reason is not None and signum == signal.SIGINT:
                raise KeyboardInterrupt  # a second Ctrl-C: out now (the save still runs)
            # Only a flag: the loop stops between steps, never inside an update.
            self._quit_reason = signal.Signals(signum).name

        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, stop)
        return previous

    def _restore_signal_handlers(self, previous: dict[int, Any]) -> None:
        for signum, handler in previous.items():
            signal.signal(signum, handler)

    # ======================================================================== display =====
    def open_window(self) -> None:
        """Starts pygame's display (the window opens with the first frame, at its size)."""
        self.window.open(joysticks=isinstance(self.teacher, GamepadTeacher))

    def close(self) -> None:
        """Closes the window (the envs stay open: they belong to the run)."""
        self._joysticks.clear()
        self.window.close()

    def _render(self) -> np.ndarray:
        env = self._env.base_env if hasattr(self._env, "base_env") else self._env
        return np.ascontiguousarray(env.render())

    def _show_frame(self) -> None:
        """Renders the scene, draws the window and starts the frame's display period."""
        if self.settings.show_scene:
            start = time.perf_counter()
            frame = self._render()
            self.timings["render"].append(time.perf_counter() - start)
            self.window.ensure(frame.shape[:2], len(self.hud_lines()))
            self.window.set_frame(frame)
        else:
            self.window.ensure(PLACEHOLDER_SIZE, len(self.hud_lines()))
        self._draw()
        now = self._now()
        # Deadlines keep to a grid of one period, so the average pace is real time
        # whatever a frame costs; a frame stays up at least half a period, so when
        # rendering and learning cannot keep up the session slows down rather than
        # flashing frames past (or racing to catch up).
        period = self._period()
        self._deadline = max(self._deadline + period, now + MIN_SHOW * period)
        self._rate_window.append(now)
        if self.event_script is not None:
            self.event_script(self)

    def achieved_speed(self) -> float:
        """Simulated seconds per wall second over the last frames."""
        if len(self._rate_window) < 2:
            return float("nan")
        span = self._rate_window[-1] - self._rate_window[0]
        return (len(self._rate_window) - 1) * self.dt / span if span > 0 else float("nan")

    def hud_lines(self) -> list[tuple[str, tuple[int, int, int]]]:
        """The heads-up display, line by line with colours."""
        white, grey, green, red, yellow = (
            (235, 235, 235),
            (160, 160, 160),
            (90, 220, 110),
            (240, 90, 80),
            (250, 210, 70),
        )
        upd = self.run.updater
        method = "BD-COACH" if upd.method == "bd_coach" else "D-COACH"
        lines: list[tuple[str, tuple[int, int, int]]] = [
            (f"{method} - {self.run.meta['task']}", white),
        ]
        if self.mode == "eval":
            lines.append((f"EVALUATION ({self._eval_left} left): no corrections", yellow))
            lines.append((f"after episode {self.state.episodes}", white))
        else:
            lines.append((f"episode {self.episode}   step {self.state.step}", white))
        minutes, seconds = divmod(int(self.state.taught_s), 60)
        lines.append(
            (f"time {self._episode_steps * self.dt:5.1f} s   taught {minutes}:{seconds:02d}", white)
        )
        achieved = self.achieved_speed()
        running = "" if math.isnan(achieved) else f" (running x{achieved:.2f})"
        lines.append((f"speed x{self.speed:.2f}{running}", grey))
        hint = slow_render_hint(
            self.timings["render"],
            self._period(),
            achieved,
            self.speed,
            self.window.frame_size,
            self.window.scale,
            self.quality,
        )
        lines += [(line, yellow) for line in hint]
        h = self.teacher.current()
        signs = " ".join({1: "+1", -1: "-1", 0: " 0"}[int(v)] for v in h.tolist())
        lines.append((f"correction now  [{signs} ]", green if bool((h != 0).any()) else white))
        signs = " ".join({1: "+1", -1: "-1", 0: " 0"}[int(v)] for v in self._last_h.tolist())
        lines.append((f"last step h     [{signs} ]", grey))
        lines.append((f"corrections given: {upd.counts['corrections']}", white))
        lines.append((f"buffer {len(self.run.buffer)} / {self.run.buffer.storage.max_size}", grey))
        last = self.state.last_eval_success
        lines.append(
            (
                "last evaluation: none yet"
                if last is None
                else f"last evaluation: {last:.0%} success",
                white if last is None else (green if last > 0 else red),
            )
        )
        if self._episode_success:
            lines.append(("this episode: SUCCESS", green))
        else:
            lines.append(("this episode: running", white))
        if self._last_outcome:
            lines.append((f"previous: {self._last_outcome}", grey))
        since = self._now() - self._last_checkpoint
        lines.append((f"saved {since:.0f} s ago", grey))
        if self.paused:
            lines.append(("PAUSED - space to resume", yellow))
        if not self.teacher.connected:
            lines.append(("NO GAMEPAD - plug one in to resume", red))
        if self.message:
            lines.append((self.message, yellow))
        lines.append(("", white))
        lines.append(("corrections:", white))
        lines += [(line, grey) for line in self.teacher.describe()]
        lines.append(("session:", white))
        lines += [(line, grey) for line in CONTROL_HELP]
        if isinstance(self.teacher, GamepadTeacher):
            buttons = self.gamepad_buttons
            lines.append(
                (
                    f"pad: button {buttons.get('pause')} pause, {buttons.get('restart')} restart",
                    grey,
                )
            )
        return lines

    def _draw(self) -> None:
        self.window.draw(self.hud_lines())

    def screenshot(self, path: str | Path) -> Path:
        """Saves the window as it is now (PNG)."""
        return self.window.save(path, self.hud_lines())

    # ==================================================================== checkpoints =====
    def _maybe_checkpoint(self) -> None:
        if self._now() - self._last_checkpoint >= self.settings.checkpoint_every_s:
            self.save(reason="periodic", wait=False)

    def _snapshot_dir(self, seq: int) -> Path:
        return self.run_dir / BUFFER_DIR / f"{SNAPSHOT_PREFIX}{seq:06d}"

    def save(self, reason: str = "manual", *, wait: bool = True) -> Path:
        """Checkpoints the session: buffer snapshot first, then the checkpoint file.

        The buffer is dumped and the payload copied here (~5 ms); syncing the
        snapshot to disk and writing the file happen on a worker thread unless
        ``wait`` (quit, signals), so a periodic save does not hold up the view.
        The main thread never touches a snapshot again once dumped.
        """
        self._join_checkpoint()
        start = time.perf_counter()
        self._snapshot_seq += 1
        seq = self._snapshot_seq
        snapshot = self._snapshot_dir(seq)
        tmp = snapshot.with_name(snapshot.name + ".tmp")
        has_data = len(self.run.buffer) > 0  # TorchRL cannot dump an unwritten storage
        if has_data:
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.rmtree(snapshot, ignore_errors=True)
            self.run.buffer.dumps(tmp)  # ~2 ms: a copy into the page cache
        payload = {
            "updater": copy.deepcopy(self.run.updater.state_dict()),
            "teacher": self.teacher.state_dict(),
            "session": copy.deepcopy(self.state.__dict__),
            "buffer_snapshot": snapshot.name if has_data else None,
            "snapshot_seq": seq,
            "pending_steps": len(self._pending),
            # Mini-batch sampling draws from torch's global generator: a resumed
            # session samples as the uninterrupted one would have.
            "torch_rng": torch.get_rng_state(),
            "reason": reason,
            "saved_at": time.time(),
        }
        self._last_checkpoint = self._now()
        self.timings["checkpoint"].append(time.perf_counter() - start)

        def write() -> None:
            try:
                if has_data:
                    _fsync_tree(tmp)  # ~30 ms on this disk: off the main thread
                    os.replace(tmp, snapshot)  # the snapshot exists whole or not at all
                # Only now may the checkpoint name the snapshot.
                save_checkpoint(self.checkpoint_path, payload, self.meta)
                self._remove_old_snapshots(keep=snapshot.name)
            except BaseException as err:  # reported by the next save
                self._checkpoint_error = err

        if wait:
            write()
        else:
            self._checkpoint_thread = threading.Thread(target=write, name="checkpoint")
            self._checkpoint_thread.start()
        if wait:
            self._join_checkpoint()
        return self.checkpoint_path

    def _join_checkpoint(self) -> None:
        if self._checkpoint_thread is not None:
            self._checkpoint_thread.join()
            self._checkpoint_thread = None
        if self._checkpoint_error is not None:
            err, self._checkpoint_error = self._checkpoint_error, None
            raise RuntimeError(f"writing the checkpoint failed: {err}") from err

    def _remove_old_snapshots(self, keep: str) -> None:
        root = self.run_dir / BUFFER_DIR
        for path in root.glob(f"{SNAPSHOT_PREFIX}*"):
            if path.name != keep:
                shutil.rmtree(path, ignore_errors=True)

    def restore(self) -> dict[str, Any]:
        """Continues from ``run_dir``'s checkpoint: networks, optimizers, counters, buffer.

        Raises :class:`~torchrl_coach.runs.checkpoint.CheckpointError` on a damaged
        file or one made with another configuration (task, method, dimensions).
        """
        try:
            payload, _ = load_checkpoint(self.checkpoint_path, self.meta)
        except CheckpointError as err:
            raise CheckpointError(
                f"cannot resume from {self.run_dir}: {err} Start it with the configuration "
                f"of that session (see {self.run_dir / 'config.yaml'})."
            ) from err
        name = payload["buffer_snapshot"]
        snapshot = self.run_dir / BUFFER_DIR / (name or "none")
        if name is not None and not (snapshot / "buffer_metadata.json").is_file():
            raise CheckpointError(f"{self.checkpoint_path} names a missing buffer {snapshot}.")
        if name is not None:
            check_buffer_snapshot(snapshot)  # TorchRL's loads would unpickle what it holds
        try:
            self.run.updater.load_state_dict(payload["updater"])
            if name is not None:
                self.run.buffer.loads(snapshot)
        except (ValueError, RuntimeError, KeyError) as err:
            raise CheckpointError(f"{self.checkpoint_path} does not fit this run: {err}") from err
        if (
            len(self.run.buffer) != self.run.updater.counts["corrections"]
            and len(self.run.buffer) < self.run.buffer.storage.max_size
        ):
            raise CheckpointError(
                f"{snapshot} holds {len(self.run.buffer)} corrections, the checkpoint counts "
                f"{self.run.updater.counts['corrections']}."
            )
        self.teacher.load_state_dict(payload["teacher"])
        torch.set_rng_state(payload["torch_rng"])
        self.state = SessionState(**payload["session"])
        self.state.resumes += 1
        self._snapshot_seq = int(payload["snapshot_seq"])
        # A snapshot a killed process left half-made (".tmp") or unreferenced goes, and so
        # do the live storages of earlier processes (the snapshot holds their data).
        live = Path(self.run.buffer.storage.scratch_dir or "").name
        for pattern in (f"{SNAPSHOT_PREFIX}*", f"{LIVE_PREFIX}*"):
            for path in (self.run_dir / BUFFER_DIR).glob(pattern):
                if path.name not in (snapshot.name, live):
                    shutil.rmtree(path, ignore_errors=True)
        return payload


def _fsync_tree(root: Path) -> None:
    """Flushes every file of a freshly dumped buffer to disk (a crash keeps it whole)."""
    for path in root.rglob("*"):
        if path.is_file():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


def delay_steps(reaction_s: float, dt: float, speed: float) -> int:
    """Frames a person sees in ``reaction_s`` seconds of wall time at ``speed``.

    The value of ``feedback_delay_steps`` that compensates a reaction time.
    """
    return max(0, round(reaction_s * speed / dt))


# ============================================================================ from a config ====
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


def load_script(path: str | Path) -> ScriptedEvents:
    """Scripted input from a JSON file: ``{"events": [{"step": 3, "type": "keydown",
    "key": "LEFT"}, ...]}``.

    Types: ``keydown``/``keyup`` (``key``: a pygame key name without ``K_``),
    ``axis`` (``axis``, ``value``), ``hat`` (``hat``, ``value``: ``[x, y]``),
    ``button_down``/``button_up`` (``button``), ``quit``; pad events take an
    ``instance_id`` (default 0).
    """
    import json

    from torchrl_coach.teachers.human import key_code

    entries = json.loads(Path(path).read_text())["events"]
    by_step: dict[int, list[pygame.event.Event]] = {}
    for e in entries:
        kind, pad = e["type"], {"instance_id": int(e.get("instance_id", 0))}
        if kind in ("keydown", "keyup"):
            etype = pygame.KEYDOWN if kind == "keydown" else pygame.KEYUP
            event = pygame.event.Event(etype, key=key_code(e["key"]))
        elif kind == "axis":
            event = pygame.event.Event(
                pygame.JOYAXISMOTION, axis=int(e["axis"]), value=float(e["value"]), **pad
            )
        elif kind == "hat":
            event = pygame.event.Event(
                pygame.JOYHATMOTION, hat=int(e["hat"]), value=tuple(e["value"]), **pad
            )
        elif kind in ("button_down", "button_up"):
            etype = pygame.JOYBUTTONDOWN if kind == "button_down" else pygame.JOYBUTTONUP
            event = pygame.event.Event(etype, button=int(e["button"]), **pad)
        elif kind == "quit":
            event = pygame.event.Event(pygame.QUIT)
        else:
            raise ValueError(f"{path}: unknown scripted event type {kind!r}.")
        by_step.setdefault(int(e["step"]), []).append(event)
    return ScriptedEvents(by_step)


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
