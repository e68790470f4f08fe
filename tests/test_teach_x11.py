"""Teaching in a real window: ``recipes/teach.py`` on an X server, driven by real key events.

A private ``Xvfb`` (Mesa's software OpenGL, like a machine without a GPU) shows
the window; ``xdotool`` types into it through the X server (XTEST), as a
keyboard would; the window's pixels are read back from the X server
(:func:`torchrl_coach.teaching.x11.grab_window`), i.e. what a person sees. Skipped only
where no X server can be started (``Xvfb`` or ``xdotool`` missing).

``TORCHRL_COACH_SCREENSHOT=docs/teaching_window.png`` saves a grab of the real
window, taken while a correction is held, there (the picture in docs/teaching.md).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pygame
import pytest
import torch
from tensordict import TensorDict

from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.teaching.display import (
    BACKGROUND,
    LINE_HEIGHT,
    PANEL_WIDTH,
    hud_font,
    hud_origin,
)
from torchrl_coach.teaching.snapshots import CHECKPOINT_NAME
from torchrl_coach.teaching.x11 import Xvfb, grab_window, start_xvfb

ROOT = Path(__file__).resolve().parents[1]
SMALL = (240, 320)  # shown at twice the size (view.scale=2)
GREEN, WHITE = (90, 220, 110), (235, 235, 235)  # the display's colours for these lines


def start_or_skip() -> Xvfb:
    if shutil.which("xdotool") is None:
        pytest.skip("xdotool is not installed (Debian: apt-get install xdotool)")
    try:
        return start_xvfb()
    except RuntimeError as err:
        pytest.skip(f"no X server could be started: {err}")


@pytest.fixture(scope="module")
def xserver():
    server = start_or_skip()
    yield server.display
    server.stop()


class LiveSession:
    """``recipes/teach.py`` in a window of the X server, with xdotool at the keyboard."""

    def __init__(
        self,
        display: str,
        run_dir: Path,
        backend: str | None,
        render: tuple[int, int] = (480, 640),
        scale: int = 1,
    ):
        self.display, self.run_dir = display, run_dir
        self.scene_size = (render[0] * scale, render[1] * scale)  # (height, width) on screen
        env = {k: v for k, v in os.environ.items() if k not in ("SDL_VIDEODRIVER", "MUJOCO_GL")}
        env.pop("PYOPENGL_PLATFORM", None)  # the backends pick their own
        env.update(DISPLAY=display, PYTHONPATH=f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}")
        if backend is not None:
            env["MUJOCO_GL"] = backend
        self.env = env
        self.log = run_dir.parent / f"{run_dir.name}.log"
        cmd = [
            sys.executable,
            str(ROOT / "recipes" / "teach.py"),
            f"hydra.run.dir={run_dir}",
            f"view.render_size=[{render[0]},{render[1]}]",
            f"view.scale={scale}",
            "eval_interval=1000000",
            "checkpoint_every_s=1000",
            "max_wall_s=60",  # a stuck session ends on its own
        ]
        with self.log.open("w") as out:
            self.proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
        self.window = 0

    def ready(self) -> LiveSession:
        """Waits for the window and gives it the keyboard focus."""
        self.window = self._find_window(timeout=90.0)
        self.xdotool("windowfocus", str(self.window))
        return self

    def output(self) -> str:
        return self.log.read_text()[-3000:]

    def xdotool(self, *args: str) -> str:
        return subprocess.run(
            ["xdotool", *args], env=self.env, capture_output=True, text=True, timeout=10
        ).stdout

    def _find_window(self, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, self.output()
            # By process: xdotool does not match SDL's UTF-8 title; GLFW's hidden window
            # (MuJoCo's context) belongs to the process too, but is never mapped.
            ids = self.xdotool("search", "--onlyvisible", "--pid", str(self.proc.pid)).split()
            if ids:
                return int(ids[0])
            time.sleep(0.2)
        raise AssertionError(f"no window within {timeout} s:\n{self.output()}")

    def grab(self) -> np.ndarray:
        assert self.proc.poll() is None, self.output()
        return grab_window(self.display, self.window)

    def scene(self, shot: np.ndarray) -> np.ndarray:
        return shot[: self.scene_size[0], : self.scene_size[1]]

    def panel(self, shot: np.ndarray) -> np.ndarray:
        return shot[:, self.scene_size[1] :]

    def hold(self, key: str, seconds: float) -> np.ndarray:
        """Holds a key, grabs the window while it is down, releases it."""
        self.xdotool("keydown", key)
        time.sleep(seconds)
        shot = self.grab()
        self.xdotool("keyup", key)
        return shot

    def quit(self) -> int:
        self.xdotool("key", "Escape")
        try:
            return self.proc.wait(timeout=30)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()


def hud_has(shot: np.ndarray, text: str, colour: tuple[int, int, int]) -> bool:
    """Whether one of the display's lines reads ``text``, pixel for pixel as the window draws it."""
    pygame.font.init()
    glyphs = hud_font().render(text, True, colour)
    line = pygame.Surface(glyphs.get_size())
    line.fill(BACKGROUND)
    line.blit(glyphs, (0, 0))
    expected = pygame.surfarray.array3d(line).transpose(1, 0, 2)
    h, w = expected.shape[:2]
    x, y = hud_origin(shot.shape[1])
    return any(
        np.array_equal(shot[top : top + h, x : x + w], expected)
        for top in range(y, shot.shape[0] - h, LINE_HEIGHT)
    )


def stored_feedback(run_dir: Path) -> torch.Tensor:
    """The feedback column of the buffer snapshot the checkpoint names, in insertion order."""
    payload, _ = load_checkpoint(run_dir / CHECKPOINT_NAME)
    storage = TensorDict.load_memmap(run_dir / "buffer" / payload["buffer_snapshot"] / "storage")
    return storage["feedback"][: payload["updater"]["counts"]["corrections"]]


def test_real_window_updates_shows_typed_corrections_and_saves_them(xserver, tmp_path) -> None:
    run_dir = tmp_path / "run"
    # As a person starts it: MUJOCO_GL unset (GLFW with a display), default view settings.
    session = LiveSession(xserver, run_dir, None).ready()
    try:
        first = session.grab()
        time.sleep(1.0)
        later = session.grab()
        # The display counts steps: consecutive grabs differ, so the window is not frozen.
        assert not np.array_equal(session.panel(first), session.panel(later))
        left = session.hold("Left", 2.0)  # screen-left: h[0] = +1
        assert hud_has(left, "correction now  [+1  0 ]", GREEN), "HUD misses the held Left"
        if os.environ.get("TORCHRL_COACH_SCREENSHOT"):
            image = pygame.surfarray.make_surface(left.transpose(1, 0, 2))
            pygame.image.save(image, os.environ["TORCHRL_COACH_SCREENSHOT"])
        time.sleep(0.5)
        away = session.hold("w", 2.0)  # away from you: h[1] = -1
        assert hud_has(away, "correction now  [ 0 -1 ]", GREEN), "HUD misses the held W"
        time.sleep(1.0)  # a few frames with nothing held: the counter stops
        last = session.grab()
        assert hud_has(last, "correction now  [ 0  0 ]", WHITE)
        # The scene moved: the policy learned from the corrections and the arm followed.
        moved = np.abs(session.scene(last).astype(int) - session.scene(first))
        assert moved.max() > 50
    finally:
        rc = session.quit()
    assert rc == 0, session.output()
    h = stored_feedback(run_dir)
    payload, _ = load_checkpoint(run_dir / CHECKPOINT_NAME)
    corrections = payload["updater"]["counts"]["corrections"]
    assert hud_has(last, f"corrections given: {corrections}", WHITE)
    # Every correction is one of the typed ones, Left's before W's, both held many frames.
    left_rows = (h == torch.tensor([1.0, 0.0])).all(-1)
    away_rows = (h == torch.tensor([0.0, -1.0])).all(-1)
    assert bool((left_rows | away_rows).all()), h
    assert int(left_rows.sum()) >= 5 and int(away_rows.sum()) >= 5
    assert int(left_rows.nonzero().max()) < int(away_rows.nonzero().min())


def test_real_window_updates_with_each_headless_backend(tmp_path) -> None:
    # Both sessions start at once, each on an X server of its own (the keyboard focus is
    # per server), so that their start-up times overlap.
    backends = ("osmesa", "egl")
    servers = [start_or_skip() for _ in backends]
    sessions: list[LiveSession] = []
    try:
        for server, backend in zip(servers, backends):
            session = LiveSession(server.display, tmp_path / backend, backend, SMALL, 2)
            sessions.append(session)
        for session in sessions:
            try:
                first = session.ready().grab()
                left = session.hold("Left", 1.5)
                assert not np.array_equal(session.panel(first), session.panel(left))
                # The scene is shown at twice its render size, the display beside it.
                assert left.shape[1] == 2 * SMALL[1] + PANEL_WIDTH
                assert left.shape[0] >= 2 * SMALL[0]
                assert hud_has(left, "correction now  [+1  0 ]", GREEN)
            finally:
                rc = session.quit()
            assert rc == 0, session.output()
            assert "session ended (quit)" in session.output()
    finally:
        for session in sessions:
            if session.proc.poll() is None:
                session.proc.kill()
        for server in servers:
            server.stop()
