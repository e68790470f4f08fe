"""Which OpenGL backend MuJoCo renders through, chosen before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported (torchrl
imports it with ``torchrl.envs``), and its default, GLFW, needs a display. So
on Linux ``torchrl_coach`` fills in ``MUJOCO_GL`` when it is unset, as its first
import: with a display, GLFW (MuJoCo's own default: nothing changes); without
one, EGL where a GPU is present and OSMesa (Mesa's software renderer)
otherwise, where GLFW could only fail. A value set by the user is kept.

All three backends render offscreen and work beside the teaching window once
SDL's window framebuffer does not use OpenGL (see
:mod:`torchrl_coach.teaching.display`); :func:`display_problems` names the
combinations that cannot work, with the backend to use instead.

This module imports nothing but the standard library: it runs before torch,
torchrl and mujoco are loaded.
"""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping
from pathlib import Path

#: MUJOCO_GL values that select GLFW on Linux (MuJoCo's ``gl_context``).
GLFW_VALUES = ("", "enable", "enabled", "on", "true", "1", "glfw", "glx")
#: Backends that need no display.
HEADLESS = ("egl", "osmesa")
#: Only Linux has a choice of backends (and DISPLAY says whether there is a screen).
LINUX = sys.platform.startswith("linux")
#: SDL video drivers that show nothing and need no display (scripted sessions, tests).
HEADLESS_VIDEO = ("dummy", "offscreen")


def has_display(environ: MutableMapping[str, str] | None = None) -> bool:
    """Whether an X11 or Wayland display is named in the environment."""
    environ = os.environ if environ is None else environ
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def has_gpu() -> bool:
    """Whether a GPU that EGL can render on is present (an NVIDIA device or a DRM render node)."""
    return Path("/dev/nvidia0").exists() or any(Path("/dev/dri").glob("renderD*"))


def default_backend(environ: MutableMapping[str, str] | None = None) -> str:
    """``glfw`` with a display; without one ``egl`` on a GPU, else ``osmesa``."""
    environ = os.environ if environ is None else environ
    if has_display(environ):
        return "glfw"
    platform = environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if platform in HEADLESS:  # MuJoCo's EGL and OSMesa contexts insist on a matching value
        return platform
    return "egl" if has_gpu() else "osmesa"


def choose_gl_backend(environ: MutableMapping[str, str] | None = None) -> str:
    """Sets ``MUJOCO_GL`` to :func:`default_backend` unless it is set; returns the backend.

    Has no effect on rendering once ``mujoco`` is imported (it read the variable then).
    """
    target = os.environ if environ is None else environ
    if not LINUX:  # macOS and Windows have one backend each (cgl, wgl): MuJoCo picks it
        return active_backend(environ)
    if not target.get("MUJOCO_GL", "").strip() and "mujoco" not in sys.modules:
        target["MUJOCO_GL"] = default_backend(target)
    return active_backend(environ)


def active_backend(environ: MutableMapping[str, str] | None = None) -> str:
    """The backend MuJoCo renders through: ``glfw``, ``egl`` or ``osmesa`` (or the raw value).

    For this process (``environ`` None) once ``mujoco`` is imported, the one it chose then;
    otherwise the one ``environ`` selects.
    """
    if environ is None:
        context = sys.modules.get("mujoco.gl_context")
        if context is not None and getattr(context, "GLContext", None) is not None:
            # MuJoCo's choice is made: report it, not the variable (which may have changed).
            return context.GLContext.__module__.rsplit(".", 1)[-1]
        environ = os.environ
    value = environ.get("MUJOCO_GL", "").strip().lower()
    return "glfw" if value in GLFW_VALUES else value


def display_problems(
    show_scene: bool = True, environ: MutableMapping[str, str] | None = None
) -> list[str]:
    """Why a teaching window (with the scene, if ``show_scene``) cannot work here; [] if it can.

    Only judged on Linux; elsewhere MuJoCo and SDL have one way each and report their own errors.
    """
    if not LINUX:
        return []
    backend = active_backend(environ)
    environ = os.environ if environ is None else environ
    problems: list[str] = []
    video = environ.get("SDL_VIDEODRIVER", "").strip().lower()
    display = has_display(environ)
    if not display and video not in HEADLESS_VIDEO:
        problems.append(
            "no display (DISPLAY and WAYLAND_DISPLAY are unset): the teaching window needs one. "
            "On a machine without a screen run it under a virtual one (xvfb-run -a python "
            "recipes/teach.py) or, for scripted sessions, set SDL_VIDEODRIVER=dummy."
        )
    if not show_scene:
        return problems
    if backend not in ("glfw", *HEADLESS):
        problems.append(
            f"MUJOCO_GL={environ.get('MUJOCO_GL')!r}: choose glfw (with a display), "
            "egl (a GPU) or osmesa (CPU only)."
        )
    elif backend == "glfw" and not display:
        problems.append(
            "MUJOCO_GL=glfw renders through the display and there is none: set "
            "MUJOCO_GL=egl on a machine with a GPU or MUJOCO_GL=osmesa on one without."
        )
    platform = environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if backend in HEADLESS and platform and platform != backend:
        problems.append(
            f"MUJOCO_GL={backend} with PYOPENGL_PLATFORM={platform}: MuJoCo's {backend} "
            f"context needs PYOPENGL_PLATFORM unset or {backend}."
        )
    return problems


# Imported first by the package: MUJOCO_GL is filled in before torchrl imports mujoco.
choose_gl_backend()
