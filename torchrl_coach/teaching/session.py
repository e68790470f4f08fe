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

import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402
from torchrl.envs.utils import step_mdp  # noqa: E402

from torchrl_coach import settings  # noqa: E402
from torchrl_coach.runs.experiment import Run  # noqa: E402
from torchrl_coach.runs.tracking import episode_metrics, log_metrics  # noqa: E402
from torchrl_coach.teachers.human import HumanTeacher, KeyboardTeacher  # noqa: E402
from torchrl_coach.teaching.controls import CONTROL_KEYS, ControlsMixin  # noqa: E402
from torchrl_coach.teaching.display import TeachingWindow, apply_render_quality  # noqa: E402
from torchrl_coach.teaching.pacing import PacingMixin, control_period  # noqa: E402
from torchrl_coach.teaching.snapshots import SESSION_KIND, SessionState, SnapshotsMixin  # noqa: E402
from torchrl_coach.teaching.view import ViewMixin  # noqa: E402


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


# The session is one object (the loop reads and sets the same state everywhere); its
# parts live in one module each as mixins: pacing, controls, view, snapshots.
class TeachingSession(PacingMixin, ControlsMixin, ViewMixin, SnapshotsMixin):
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

    @property
    def step(self) -> int:
        """Training steps taken so far (the index of the step whose frame is on screen)."""
        return self.state.step

    @property
    def episode(self) -> int:
        """The number of the current training episode (1-based)."""
        return self.state.episodes + 1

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
        metrics = episode_metrics(
            self.state.episodes, self._episode_steps, self._episode_corrections, success
        )
        log_metrics(self.loggers, metrics, self.state.step)
        interval = self.settings.eval_interval
        if interval and self.state.episodes % interval == 0:
            self._eval_left = self.settings.eval_episodes
            self._eval_results = []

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
