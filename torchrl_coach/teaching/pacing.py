"""Real-time pacing of a teaching session: one frame per env step at ``dt / speed`` s.

Frames are due on a grid of ``dt / speed`` seconds of wall time, so the average pace
is real time whatever one frame costs (see :mod:`torchrl_coach.teaching.session`).
"""

from __future__ import annotations

import sys
import time

from torchrl.envs import EnvBase

SPEED_STEP = 1.25
#: The shortest time a frame stays on screen, as a fraction of the period.
MIN_SHOW = 0.5
SPEED_RANGE = (0.05, 8.0)  # what the - and = keys can reach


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


def delay_steps(reaction_s: float, dt: float, speed: float) -> int:
    """Frames a person sees in ``reaction_s`` seconds of wall time at ``speed``.

    The value of ``feedback_delay_steps`` that compensates a reaction time.
    """
    return max(0, round(reaction_s * speed / dt))


class PacingMixin:
    """The frame clock of :class:`~torchrl_coach.teaching.session.TeachingSession`."""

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

    def achieved_speed(self) -> float:
        """Simulated seconds per wall second over the last frames."""
        if len(self._rate_window) < 2:
            return float("nan")
        span = self._rate_window[-1] - self._rate_window[0]
        return (len(self._rate_window) - 1) * self.dt / span if span > 0 else float("nan")
