"""A person as the teacher: corrections from a keyboard or a gamepad.

A person is one more :class:`~torchrl_coach.teachers.simulated.Teacher`: the teacher
transform asks it for ``h_t`` at every step and everything downstream (buffer,
updates, logging) is the same code as with the simulated teacher. What differs
is where ``h`` comes from: the input devices, read through pygame events by the
teaching session (:mod:`torchrl_coach.teaching.session`), which calls
:meth:`HumanTeacher.handle_event` for every event and :meth:`HumanTeacher.latch`
when a frame's display period ends.

Corrections are the thesis' binary signals: per action dimension ``-1``, ``0``
or ``+1``. A key held gives its sign; a stick axis past a dead zone gives the
sign of its deflection (its magnitude is ignored, as the thesis' joystick
corrections were); a hat (d-pad) gives the sign of each of its two components.
Opposite inputs on the same dimension at the same time cancel out.

Timing: the feedback of step ``t`` is what the person did while frame ``t``
was on screen. A key held at any moment of the frame counts, so a tap pressed
and released within one frame is not lost (it would be if only the state at the
end of the frame were read). See :mod:`torchrl_coach.teaching.session` for the
reaction-delay option.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402

from torchrl_coach import settings  # noqa: E402
from torchrl_coach.teachers.simulated import Teacher  # noqa: E402


def key_code(name: str) -> int:
    """pygame's key code for a key name as pygame spells its constants without ``K_``.

    ``"LEFT"``, ``"UP"``, ``"a"``, ``"w"``, ``"SPACE"``, ``"BACKSPACE"``...
    """
    code = getattr(pygame, f"K_{name}", None)
    if code is None:
        raise ValueError(
            f"unknown key {name!r}: use the name of a pygame constant without 'K_' "
            "(e.g. 'LEFT', 'a', 'SPACE')."
        )
    return int(code)


@dataclass(frozen=True)
class KeyBinding:
    """Keys that ask for ``sign`` on action dimension ``dim``."""

    keys: tuple[str, ...]
    dim: int
    sign: int
    label: str


@dataclass(frozen=True)
class AxisBinding:
    """A stick axis: past the dead zone, ``sign * sign(value)`` on dimension ``dim``."""

    axis: int
    dim: int
    sign: int
    label: str = ""


@dataclass(frozen=True)
class HatBinding:
    """One component (0: left/right, 1: down/up) of a hat: ``sign * value`` on ``dim``."""

    hat: int
    component: int
    dim: int
    sign: int
    label: str = ""


@dataclass(frozen=True)
class ButtonBinding:
    """A button held: ``sign`` on dimension ``dim``."""

    button: int
    dim: int
    sign: int
    label: str = ""


# --- default maps -------------------------------------------------------------------------
# The maps follow what the default camera shows, so that a key moves the arm the
# way its arrow points on screen.
#
# KUKA ("overview" camera, looking from the table's far side towards the robot
# base): screen-right is -x, screen-down (towards the viewer) is +y.
KUKA_KEYS: tuple[KeyBinding, ...] = (
    KeyBinding(("LEFT", "a"), 0, +1, "left"),
    KeyBinding(("RIGHT", "d"), 0, -1, "right"),
    KeyBinding(("UP", "w"), 1, -1, "away from you"),
    KeyBinding(("DOWN", "s"), 1, +1, "towards you"),
)
# Meta-World (its default camera, behind the robot): screen-right is +x, screen-up
# (away from the viewer) is +y; the third dimension is height and the fourth the
# gripper (+1 closes it). plate-slide never needs the gripper, but the pair of keys
# keeps every Meta-World task teachable.
METAWORLD_KEYS: tuple[KeyBinding, ...] = (
    KeyBinding(("RIGHT", "d"), 0, +1, "right"),
    KeyBinding(("LEFT", "a"), 0, -1, "left"),
    KeyBinding(("UP", "w"), 1, +1, "away from you"),
    KeyBinding(("DOWN", "s"), 1, -1, "towards you"),
    KeyBinding(("r",), 2, +1, "up"),
    KeyBinding(("f",), 2, -1, "down"),
    KeyBinding(("e",), 3, +1, "close gripper"),
    KeyBinding(("q",), 3, -1, "open gripper"),
)
# Gamepad axes as SDL numbers them for an Xbox-style pad on Linux (0/1: left stick
# x/y, positive right/down; 4: right stick y); hat 0 is the d-pad (y positive up).
KUKA_GAMEPAD = {
    "axes": (AxisBinding(0, 0, -1, "left stick"), AxisBinding(1, 1, +1, "left stick")),
    "hats": (HatBinding(0, 0, 0, -1, "d-pad"), HatBinding(0, 1, 1, -1, "d-pad")),
    "buttons": (),
}
METAWORLD_GAMEPAD = {
    "axes": (
        AxisBinding(0, 0, +1, "left stick"),
        AxisBinding(1, 1, -1, "left stick"),
        AxisBinding(4, 2, -1, "right stick up/down"),
    ),
    "hats": (HatBinding(0, 0, 0, +1, "d-pad"), HatBinding(0, 1, 1, +1, "d-pad")),
    "buttons": (ButtonBinding(0, 3, +1, "close gripper"), ButtonBinding(1, 3, -1, "open gripper")),
}


def default_key_map(task_family: str) -> tuple[KeyBinding, ...]:
    """The key map for ``"kuka"`` (2 dimensions) or ``"metaworld"`` (4 dimensions)."""
    maps = {"kuka": KUKA_KEYS, "metaworld": METAWORLD_KEYS}
    if task_family not in maps:
        raise ValueError(f"no key map for task family {task_family!r}; choose one of {list(maps)}.")
    return maps[task_family]


def default_gamepad_map(task_family: str) -> dict[str, tuple[Any, ...]]:
    """The gamepad map (``axes``, ``hats``, ``buttons``) for ``"kuka"`` or ``"metaworld"``."""
    maps = {"kuka": KUKA_GAMEPAD, "metaworld": METAWORLD_GAMEPAD}
    if task_family not in maps:
        raise ValueError(
            f"no gamepad map for task family {task_family!r}; choose one of {list(maps)}."
        )
    return maps[task_family]


def _check_binding(dim: int, sign: int, action_dim: int, what: str) -> None:
    if not 0 <= dim < action_dim:
        raise ValueError(f"{what}: dimension {dim} is outside the {action_dim} action dimensions.")
    if sign not in (-1, 1):
        raise ValueError(f"{what}: sign must be -1 or +1, got {sign}.")


class HumanTeacher(Teacher):
    """A person's corrections, fed by pygame events.

    Subclasses turn events into a per-dimension *held* state (:meth:`_held`);
    this class turns that into feedback per frame:

    * :meth:`handle_event` is called by the session for every pygame event.
    * :meth:`latch` is called when the display period of a frame ends: per
      dimension, the feedback of that frame's step is the sign held at that
      moment if non-zero, else the last non-zero sign held at any moment while
      the frame was on screen (a short tap, or a key released during the frame,
      still counts for it).
    * :meth:`_feedback` (asked by the teacher transform at the env step) returns
      the latched value once; a step that was never latched gets no correction.

    Args:
        action_dim: the number of action dimensions.
    """

    def __init__(self, action_dim: int) -> None:
        super().__init__()
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}.")
        self.action_dim = int(action_dim)
        self._seen = torch.zeros(self.action_dim)
        self._latched: torch.Tensor | None = None
        #: False while the input device is missing (the session pauses then).
        self.connected = True

    # --- input ---------------------------------------------------------------------------
    def _held(self) -> torch.Tensor:
        """The net sign per dimension of what is held right now."""
        raise NotImplementedError

    def _update(self, event: pygame.event.Event) -> bool:
        """Updates the held state from ``event``; True if it concerned corrections."""
        raise NotImplementedError

    def handle_event(self, event: pygame.event.Event) -> bool:
        """Feeds one pygame event; True if the teacher used it."""
        used = self._update(event)
        if used:
            held = self._held()
            self._seen = torch.where(held != 0, held, self._seen)
        return used

    def current(self) -> torch.Tensor:
        """What the feedback would be if the frame ended now (for the display)."""
        held = self._held()
        return torch.where(held != 0, held, self._seen)

    def latch(self) -> torch.Tensor:
        """Ends a frame: fixes and returns the feedback of the step it showed."""
        self._latched = self.current()
        # What is still held when the next frame appears counts for it too, even if
        # it is released before that frame ends.
        self._seen = self._held().clone()
        return self._latched.clone()

    def release_all(self) -> None:
        """Forgets every held input (e.g. when the window loses focus)."""
        self._seen = torch.zeros(self.action_dim)

    # --- Teacher API ----------------------------------------------------------------------
    def _feedback(self, tensordict: TensorDictBase) -> torch.Tensor:
        action = tensordict.get(self.action_key)
        if action.shape[-1] != self.action_dim:
            raise ValueError(
                f"{type(self).__name__} maps {self.action_dim} action dimensions, the action "
                f"has {action.shape[-1]}."
            )
        h = self._latched if self._latched is not None else torch.zeros(self.action_dim)
        self._latched = None  # one latched frame answers one step, never two
        return h.to(action).expand_as(action).clone()

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self._latched = None

    # --- for the display and the docs --------------------------------------------------------
    def describe(self) -> list[str]:
        """Lines that say which input corrects which dimension and how."""
        return []


class KeyboardTeacher(HumanTeacher):
    """Corrections from keys held in the pygame window.

    Args:
        key_map: which keys give which sign on which dimension
            (default: :data:`KUKA_KEYS` for 2 dimensions, :data:`METAWORLD_KEYS`
            for 4).
        action_dim: the number of action dimensions.

    Examples:
        >>> import pygame, torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach.teachers.human import KUKA_KEYS, KeyboardTeacher
        >>> teacher = KeyboardTeacher(KUKA_KEYS, action_dim=2)
        >>> _ = teacher.handle_event(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_UP))
        >>> teacher.latch()
        tensor([ 0., -1.])
        >>> teacher(TensorDict(action=torch.zeros(2)))
        tensor([ 0., -1.])
    """

    def __init__(self, key_map: Sequence[KeyBinding], action_dim: int) -> None:
        super().__init__(action_dim)
        self.key_map = tuple(key_map)
        self._bindings: dict[int, tuple[int, int]] = {}
        for binding in self.key_map:
            _check_binding(binding.dim, binding.sign, action_dim, f"keys {binding.keys}")
            for name in binding.keys:
                code = key_code(name)
                if code in self._bindings:
                    raise ValueError(f"key {name!r} is bound twice in the key map.")
                self._bindings[code] = (binding.dim, binding.sign)
        self._down: set[int] = set()

    @property
    def key_codes(self) -> frozenset[int]:
        """Every key that gives corrections (the session keeps its control keys apart)."""
        return frozenset(self._bindings)

    def _held(self) -> torch.Tensor:
        h = torch.zeros(self.action_dim)
        for code in self._down:
            dim, sign = self._bindings[code]
            h[dim] += sign
        return torch.sign(h)

    def _update(self, event: pygame.event.Event) -> bool:
        if event.type not in (pygame.KEYDOWN, pygame.KEYUP):
            return False
        key = getattr(event, "key", None)
        if key not in self._bindings:
            return False
        if event.type == pygame.KEYDOWN:
            self._down.add(key)
        else:
            self._down.discard(key)
        return True

    def release_all(self) -> None:
        super().release_all()
        self._down.clear()

    def describe(self) -> list[str]:
        lines = []
        for b in self.key_map:
            keys = "/".join(pygame.key.name(key_code(k)) if len(k) > 1 else k for k in b.keys)
            lines.append(f"{keys}: {b.label} (h[{b.dim}]={b.sign:+d})")
        return lines


class GamepadTeacher(HumanTeacher):
    """Corrections from a gamepad's sticks, hat (d-pad) and buttons.

    Args:
        axes, hats, buttons: the bindings (see :func:`default_gamepad_map`).
        action_dim: the number of action dimensions.
        dead_zone: a stick deflection at or under this magnitude gives no
            correction (sticks rarely rest at exactly 0).

    Only events of the active pad (the first one connected) count. When it is
    unplugged, :attr:`connected` turns False and its inputs are dropped; the
    session pauses until a pad is plugged in again (:meth:`connect`).
    """

    def __init__(
        self,
        *,
        axes: Iterable[AxisBinding] = (),
        hats: Iterable[HatBinding] = (),
        buttons: Iterable[ButtonBinding] = (),
        action_dim: int,
        dead_zone: float = 0.25,
    ) -> None:
        super().__init__(action_dim)
        settings.dead_zone(dead_zone)
        self.axes, self.hats, self.buttons = tuple(axes), tuple(hats), tuple(buttons)
        for b in self.axes:
            _check_binding(b.dim, b.sign, action_dim, f"axis {b.axis}")
        for b in self.hats:
            _check_binding(b.dim, b.sign, action_dim, f"hat {b.hat}")
            if b.component not in (0, 1):
                raise ValueError(f"hat {b.hat}: component must be 0 (x) or 1 (y).")
        for b in self.buttons:
            _check_binding(b.dim, b.sign, action_dim, f"button {b.button}")
        self.dead_zone = float(dead_zone)
        self.instance_id: int | None = None
        self.name = ""
        self.connected = False
        self._axis: dict[int, float] = {}
        self._hat: dict[int, tuple[int, int]] = {}
        self._pressed: set[int] = set()

    # --- hot-plug ------------------------------------------------------------------------------
    def connect(self, instance_id: int, name: str = "gamepad") -> None:
        """Makes the pad ``instance_id`` the active one."""
        self.instance_id, self.name, self.connected = int(instance_id), name, True
        self.release_all()

    def disconnect(self) -> None:
        """The active pad is gone: nothing it held counts any more."""
        self.instance_id, self.connected = None, False
        self.release_all()

    def release_all(self) -> None:
        super().release_all()
        self._axis.clear()
        self._hat.clear()
        self._pressed.clear()

    # --- input ---------------------------------------------------------------------------------
    def _sign(self, value: float) -> int:
        return 0 if abs(value) <= self.dead_zone else (1 if value > 0 else -1)

    def _held(self) -> torch.Tensor:
        h = torch.zeros(self.action_dim)
        for b in self.axes:
            h[b.dim] += b.sign * self._sign(self._axis.get(b.axis, 0.0))
        for b in self.hats:
            h[b.dim] += b.sign * self._hat.get(b.hat, (0, 0))[b.component]
        for b in self.buttons:
            h[b.dim] += b.sign * (b.button in self._pressed)
        return torch.sign(h)

    def _update(self, event: pygame.event.Event) -> bool:
        if event.type not in (
            pygame.JOYAXISMOTION,
            pygame.JOYHATMOTION,
            pygame.JOYBUTTONDOWN,
            pygame.JOYBUTTONUP,
        ):
            return False
        if not self.connected or getattr(event, "instance_id", None) != self.instance_id:
            return False
        if event.type == pygame.JOYAXISMOTION:
            self._axis[int(event.axis)] = float(event.value)
            return any(b.axis == event.axis for b in self.axes)
        if event.type == pygame.JOYHATMOTION:
            x, y = event.value
            self._hat[int(event.hat)] = (int(x), int(y))
            return any(b.hat == event.hat for b in self.hats)
        if event.type == pygame.JOYBUTTONDOWN:
            self._pressed.add(int(event.button))
        else:
            self._pressed.discard(int(event.button))
        return any(b.button == event.button for b in self.buttons)

    def describe(self) -> list[str]:
        lines = [f"axis {b.axis} ({b.label}): h[{b.dim}] = {b.sign:+d} x sign" for b in self.axes]
        lines += [
            f"hat {b.hat} {'xy'[b.component]} ({b.label}): h[{b.dim}] = {b.sign:+d} x value"
            for b in self.hats
        ]
        lines += [f"button {b.button} ({b.label}): h[{b.dim}]={b.sign:+d}" for b in self.buttons]
        lines.append(f"dead zone {self.dead_zone:.2f}")
        return lines


def _bindings(cls: Callable[..., Any], entries: Any) -> tuple[Any, ...]:
    return tuple(cls(**dict(e)) for e in entries)


def make_human_teacher(
    kind: str, task_family: str, action_dim: int, options: Mapping[str, Any] | None = None
) -> HumanTeacher:
    """A :class:`KeyboardTeacher` or :class:`GamepadTeacher` from config values.

    ``options`` may hold ``keys`` (a list of ``{keys, dim, sign, label}``) for the
    keyboard, or ``axes``/``hats``/``buttons`` and ``dead_zone`` for a gamepad;
    missing maps default to the task family's.
    """
    options = dict(options or {})
    if kind == "keyboard":
        keys = options.get("keys")
        key_map = (
            default_key_map(task_family)
            if keys is None
            else tuple(
                KeyBinding(tuple(e["keys"]), int(e["dim"]), int(e["sign"]), str(e.get("label", "")))
                for e in keys
            )
        )
        return KeyboardTeacher(key_map, action_dim)
    if kind == "gamepad":
        defaults = default_gamepad_map(task_family)
        parts = {
            "axes": AxisBinding,
            "hats": HatBinding,
            "buttons": ButtonBinding,
        }
        maps = {
            name: defaults[name] if options.get(name) is None else _bindings(cls, options[name])
            for name, cls in parts.items()
        }
        return GamepadTeacher(
            **maps, action_dim=action_dim, dead_zone=float(options.get("dead_zone", 0.25))
        )
    raise ValueError(f"unknown human teacher {kind!r}; choose 'keyboard' or 'gamepad'.")
