"""Scripted input for a teaching session: pygame events posted at given steps (tests, demos)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame  # noqa: E402

if TYPE_CHECKING:
    from torchrl_coach.teaching.session import TeachingSession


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
