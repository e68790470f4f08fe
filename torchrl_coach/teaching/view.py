"""What a teaching session shows: the scene, and the heads-up display beside it."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from torchrl_coach.teachers.human import GamepadTeacher
from torchrl_coach.teaching.controls import CONTROL_HELP
from torchrl_coach.teaching.display import PLACEHOLDER_SIZE, slow_render_hint
from torchrl_coach.teaching.pacing import MIN_SHOW


class ViewMixin:
    """The window of :class:`~torchrl_coach.teaching.session.TeachingSession`."""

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
