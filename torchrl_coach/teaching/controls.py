"""A teaching session's input: its own keys, gamepad hot-plugging and signals.

Correction keys go to the teacher (:mod:`torchrl_coach.teachers.human`); the
session keeps the keys that pause, restart, quit and change the speed.
"""

from __future__ import annotations

import os
import signal
import threading
from typing import Any

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame  # noqa: E402

from torchrl_coach.teachers.human import GamepadTeacher  # noqa: E402
from torchrl_coach.teaching.pacing import SPEED_RANGE, SPEED_STEP  # noqa: E402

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


class ControlsMixin:
    """Events and signals of :class:`~torchrl_coach.teaching.session.TeachingSession`."""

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
