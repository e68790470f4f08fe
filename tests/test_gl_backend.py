"""MuJoCo's GL backend by default, and the display combinations that cannot work."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_coach import gl_backend
from torchrl_coach.gl_backend import default_backend, display_problems
from torchrl_coach.teaching.display import FRAMEBUFFER_HINT, disable_framebuffer_acceleration

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("environ", "gpu", "expected"),
    [
        ({"DISPLAY": ":0"}, False, "glfw"),
        ({"DISPLAY": ":0"}, True, "glfw"),
        ({"WAYLAND_DISPLAY": "wayland-0"}, False, "glfw"),
        ({}, True, "egl"),
        ({}, False, "osmesa"),
        ({"PYOPENGL_PLATFORM": "osmesa"}, True, "osmesa"),  # MuJoCo's context would refuse egl
    ],
)
def test_default_backend_follows_display_and_gpu(monkeypatch, environ, gpu, expected) -> None:
    monkeypatch.setattr(gl_backend, "has_gpu", lambda: gpu)
    assert default_backend(environ) == expected


def test_import_fills_in_mujoco_gl_before_mujoco_reads_it() -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    env.pop("WAYLAND_DISPLAY", None)
    env.update(PYTHONPATH=str(ROOT), PYOPENGL_PLATFORM="osmesa")
    code = (
        "import os, torchrl_coach, mujoco.gl_context as c; "
        "print(os.environ['MUJOCO_GL'], c.GLContext.__module__)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.stdout.split() == ["osmesa", "mujoco.osmesa"], out.stderr[-2000:]


def test_combinations_that_cannot_work_are_named_with_the_fix() -> None:
    ok = {"DISPLAY": ":0", "MUJOCO_GL": "glfw"}
    assert display_problems(True, ok) == []
    assert display_problems(True, {"SDL_VIDEODRIVER": "dummy", "MUJOCO_GL": "osmesa"}) == []
    (problem,) = display_problems(True, {"SDL_VIDEODRIVER": "dummy", "MUJOCO_GL": "glfw"})
    assert "MUJOCO_GL=glfw" in problem and "MUJOCO_GL=egl" in problem and "osmesa" in problem
    (problem,) = display_problems(False, {"MUJOCO_GL": "glfw"})
    assert "no display" in problem and "xvfb-run" in problem
    (problem,) = display_problems(True, {"DISPLAY": ":0", "MUJOCO_GL": "wgl"})
    assert "MUJOCO_GL='wgl'" in problem
    mismatch = {"DISPLAY": ":0", "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "osmesa"}
    (problem,) = display_problems(True, mismatch)
    assert "PYOPENGL_PLATFORM=osmesa" in problem


def test_teach_config_refuses_a_window_without_display(monkeypatch) -> None:
    from hydra import compose, initialize_config_dir

    from torchrl_coach.teaching.build import validate_teach_config

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("teach", overrides=["view.scale=0"])
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ValueError, match="no display") as info:
        validate_teach_config(cfg)
    assert "view.scale=0" in str(info.value)


def test_window_framebuffer_never_uses_opengl() -> None:
    environ: dict[str, str] = {}
    disable_framebuffer_acceleration(environ)
    assert environ == {FRAMEBUFFER_HINT: "0"}
    environ = {FRAMEBUFFER_HINT: "1"}
    with pytest.warns(UserWarning, match="ignored"):
        disable_framebuffer_acceleration(environ)
    assert environ[FRAMEBUFFER_HINT] == "0"
