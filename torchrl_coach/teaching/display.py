"""The teaching window: MuJoCo's offscreen render with the heads-up display beside it.

Why SDL's framebuffer acceleration is off: pygame draws into a software
surface that SDL copies to the window at every ``flip()``. By default SDL may
do that copy through an OpenGL renderer of its own (the "framebuffer
acceleration", on for X11 whenever OpenGL is available). That renderer keeps
its own idea of the current OpenGL context per thread, and MuJoCo's
``Renderer`` makes its own context current behind it at every frame. On an
X11 display with Mesa this froze the window on its first frame with GLFW
(SDL's copy then lands in MuJoCo's offscreen context), crashed ``flip()`` with
OSMesa (a segmentation fault) and failed with ``BadMatch`` in
``glXMakeCurrent`` with EGL. With the hint ``SDL_FRAMEBUFFER_ACCELERATION=0``
SDL copies the surface with plain X11 calls (XShm), never touches OpenGL, and
the window updates with every backend; the copy of a 980 x 480 window costs
about a millisecond. The hint is read when the window is created, so it is set
just before.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import MutableMapping, Sequence
from pathlib import Path

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np  # noqa: E402
import pygame  # noqa: E402

from torchrl_coach.gl_backend import has_gpu  # noqa: E402

PANEL_WIDTH = 340
LINE_HEIGHT = 18
PLACEHOLDER_SIZE = (360, 480)
#: Status lines that may appear after the window opened (pause, gamepad, message, 2 of hint).
SPARE_LINES = 5
BACKGROUND = (25, 25, 30)
FONT_SIZE = 20
GLYPH_CACHE = 256  # rendered display lines kept
FRAMEBUFFER_HINT = "SDL_FRAMEBUFFER_ACCELERATION"
#: The display suggests a smaller render once the median render of the last frames takes
#: more than this share of a frame period and the session runs below 90 % of the speed asked.
SLOW_RENDER_SHARE = 0.5
SMALLEST_HINTED = 120  # rows: below that the scene is hard to read, even scaled up

HudLines = Sequence[tuple[str, tuple[int, int, int]]]
#: ``view.quality``: ``full`` renders as MuJoCo does by default (4x multisampling, shadows);
#: ``fast`` turns both off, about 5x cheaper in software at 640 x 480 (docs/teaching.md);
#: ``auto``: ``full`` where a GPU is present, else ``fast``.
RENDER_QUALITIES = ("auto", "full", "fast")


def disable_framebuffer_acceleration(environ: MutableMapping[str, str] | None = None) -> None:
    """Makes SDL copy the window surface without OpenGL (see the module docstring)."""
    environ = os.environ if environ is None else environ
    value = environ.get(FRAMEBUFFER_HINT)
    if value is not None and value.strip().lower() not in ("0", "false"):
        warnings.warn(
            f"{FRAMEBUFFER_HINT}={value} ignored: an OpenGL window framebuffer stops updating "
            "(or crashes) once MuJoCo renders in the same process.",
            stacklevel=2,
        )
    environ[FRAMEBUFFER_HINT] = "0"


def resolve_quality(quality: str) -> str:
    """``full`` or ``fast`` for a ``view.quality`` value."""
    if quality not in RENDER_QUALITIES:
        raise ValueError(f"view.quality={quality!r}: choose one of {list(RENDER_QUALITIES)}.")
    if quality == "auto":
        return "full" if has_gpu() else "fast"
    return quality


def apply_render_quality(env: object, quality: str) -> str:
    """Sets the render quality on the env's ``MjModel``; returns ``full`` or ``fast``.

    Takes effect for a renderer created afterwards (the KUKA and Meta-World envs create
    theirs at the first ``render()``): the multisample count is fixed with the OpenGL
    context, shadows are drawn for each light that casts them. Neither changes the physics.
    """
    quality = resolve_quality(quality)
    if quality == "full":
        return quality
    model = getattr(env, "model", None) or getattr(getattr(env, "_env", None), "model", None)
    if model is None:
        raise ValueError(f"view.quality={quality}: {type(env).__name__} has no MuJoCo model.")
    model.vis.quality.offsamples = 0
    model.light_castshadow[:] = 0
    return quality


def hud_origin(window_width: int) -> tuple[int, int]:
    """Where the display's first line is drawn (x, y); line ``i`` is ``i * LINE_HEIGHT`` below."""
    return window_width - PANEL_WIDTH + 12, 10


def hud_font() -> pygame.font.Font:
    """The display's font (pygame's default font; needs ``pygame.font.init()``)."""
    return pygame.font.Font(None, FONT_SIZE)


def slow_render_hint(
    renders: Sequence[float],
    period: float,
    achieved: float,
    asked: float,
    render_size: tuple[int, int] | None,
    scale: float,
    quality: str = "fast",
) -> list[str]:
    """What to change when rendering holds the session below real time (display lines), or [].

    ``renders``: recent render times [s]; ``render_size``: (height, width) of the frames.
    Halving both sides makes a software render about 2 to 4 times cheaper
    (``benchmarks/bench_teach_display.py``); the window keeps its size with twice the scale.
    """
    if render_size is None or len(renders) < 10 or not achieved < 0.9 * asked:
        return []
    recent = sorted(renders[-20:])
    median = recent[len(recent) // 2]
    if median <= SLOW_RENDER_SHARE * period:
        return []
    h, w = render_size
    slow = f"slow render ({1e3 * median:.0f} ms a frame), try:"
    if quality == "full":
        return [slow, "  view.quality=fast"]
    if h // 2 < SMALLEST_HINTED:
        return [slow, "  a lower speed (- key)"]
    return [slow, f"  view.render_size=[{h // 2},{w // 2}] view.scale={2 * scale:g}"]


class TeachingWindow:
    """The pygame window: the scene, scaled by ``scale``, and the display's lines beside it.

    The window opens with the first frame, whose size (times ``scale``) it takes.
    """

    def __init__(self, title: str, scale: float = 1.0) -> None:
        if not scale > 0:
            raise ValueError(f"view.scale must be > 0, got {scale}.")
        self.title = title
        self.scale = float(scale)
        self.screen: pygame.Surface | None = None
        self.font: pygame.font.Font | None = None
        self.scene_rect = (PLACEHOLDER_SIZE[1], PLACEHOLDER_SIZE[0])  # (width, height)
        self._frame: pygame.Surface | None = None
        # Rendered lines by (text, colour): most of the display (the key map, the task) is
        # the same every frame, and rendering text is most of a frame's drawing.
        self._glyphs: dict[tuple[str, tuple[int, int, int]], pygame.Surface] = {}
        #: (height, width) of the last frame rendered; None before the first.
        self.frame_size: tuple[int, int] | None = None

    @property
    def is_open(self) -> bool:
        return self.screen is not None

    def open(self, joysticks: bool = False) -> None:
        """Starts pygame's display, font and (for a gamepad) joystick modules."""
        disable_framebuffer_acceleration()
        pygame.display.init()
        pygame.font.init()
        if joysticks:
            pygame.joystick.init()
        self.font = hud_font()

    def ensure(self, scene_size: tuple[int, int], hud_line_count: int) -> None:
        """Opens the window for a scene of ``(height, width)`` pixels, once."""
        if self.screen is not None:
            return
        height, width = (round(self.scale * n) for n in scene_size)
        self.scene_rect = (width, height)
        # Tall enough for the display, the key map and the status lines that may come.
        panel = LINE_HEIGHT * (hud_line_count + SPARE_LINES) + 20
        self.screen = pygame.display.set_mode((width + PANEL_WIDTH, max(height, panel)))
        pygame.display.set_caption(self.title)

    def set_frame(self, frame: np.ndarray) -> None:
        """The scene to show from now on: an (H, W, 3) uint8 RGB array."""
        h, w = frame.shape[:2]
        self.frame_size = (h, w)
        surface = pygame.image.frombuffer(frame.tobytes(), (w, h), "RGB")
        if self.scene_rect != (w, h):
            # Bilinear: a small render scaled up stays smooth (about 1 ms at 640 x 480).
            surface = pygame.transform.smoothscale(surface, self.scene_rect)
        self._frame = surface

    def draw(self, lines: HudLines) -> None:
        screen, font = self.screen, self.font
        if screen is None or font is None:
            return
        screen.fill(BACKGROUND)
        if self._frame is not None:
            screen.blit(self._frame, (0, 0))
        else:
            pygame.draw.rect(screen, (70, 70, 75), (0, 0, *self.scene_rect))
        x, y = hud_origin(screen.get_width())
        if len(self._glyphs) > GLYPH_CACHE:
            self._glyphs.clear()  # counters change every frame: keep the cache small
        for text, colour in lines:
            if text:
                glyphs = self._glyphs.get((text, colour))
                if glyphs is None:
                    glyphs = self._glyphs[text, colour] = font.render(text, True, colour)
                screen.blit(glyphs, (x, y))
            y += LINE_HEIGHT
        pygame.display.flip()

    def save(self, path: str | Path, lines: HudLines) -> Path:
        """Draws the window and saves it as it is now (PNG)."""
        if self.screen is None:
            raise RuntimeError("the window is not open.")
        self.draw(lines)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        pygame.image.save(self.screen, str(path))
        return path

    def close(self) -> None:
        self.screen = None
        if pygame.display.get_init():
            pygame.display.quit()
