"""The teaching window's pieces: render quality, scaling, the slow-render hint (headless)."""

from __future__ import annotations

import numpy as np
import pygame
import pytest

from torchrl_coach.envs.kuka import make_kuka_env
from torchrl_coach.teaching import display as teaching_display
from torchrl_coach.teaching.display import (
    PANEL_WIDTH,
    TeachingWindow,
    apply_render_quality,
    resolve_quality,
    slow_render_hint,
)


def test_quality_fast_turns_off_multisampling_and_shadows_only_when_asked(monkeypatch) -> None:
    envs = [
        make_kuka_env("kuka-push-box", seed=0, render_mode="rgb_array", render_size=(120, 160))
        for _ in range(2)
    ]
    samples = int(envs[0].model.vis.quality.offsamples)
    shadows = envs[0].model.light_castshadow.copy()
    assert samples > 0 and shadows.any()  # MuJoCo's defaults: something to turn off
    assert apply_render_quality(envs[0], "full") == "full"
    assert envs[0].model.vis.quality.offsamples == samples
    assert np.array_equal(envs[0].model.light_castshadow, shadows)
    assert apply_render_quality(envs[1], "fast") == "fast"
    assert envs[1].model.vis.quality.offsamples == 0 and not envs[1].model.light_castshadow.any()
    for env in envs:
        env.reset()
    full, fast = (env.render() for env in envs)
    # The same scene (same seed), rendered without shadows or smoothed edges: still a
    # scene (not a blank frame), and not the same pixels.
    assert full.std() > 20 and fast.std() > 20 and not np.array_equal(fast, full)
    for env in envs:
        env.close()
    monkeypatch.setattr(teaching_display, "has_gpu", lambda: True)
    assert resolve_quality("auto") == "full"
    monkeypatch.setattr(teaching_display, "has_gpu", lambda: False)
    assert resolve_quality("auto") == "fast"
    with pytest.raises(ValueError, match="view.quality='best'"):
        resolve_quality("best")
    with pytest.raises(ValueError, match="no MuJoCo model"):
        apply_render_quality(object(), "fast")


def test_slow_render_hint_names_the_next_setting_to_try() -> None:
    slow, fast = [0.040] * 20, [0.010] * 20  # seconds per render, for a 50 ms period
    assert slow_render_hint(fast, 0.05, 0.6, 1.0, (480, 640), 1.0, "fast") == []
    assert slow_render_hint(slow, 0.05, 0.95, 1.0, (480, 640), 1.0, "fast") == []
    assert slow_render_hint(slow[:5], 0.05, 0.6, 1.0, (480, 640), 1.0, "fast") == []
    lines = slow_render_hint(slow, 0.05, 0.6, 1.0, (480, 640), 1.0, "full")
    assert "40 ms" in lines[0] and "view.quality=fast" in lines[1]
    lines = slow_render_hint(slow, 0.05, 0.6, 1.0, (480, 640), 1.0, "fast")
    assert "view.render_size=[240,320] view.scale=2" in lines[1]
    lines = slow_render_hint(slow, 0.05, 0.6, 1.0, (240, 320), 2.0, "fast")
    assert "view.render_size=[120,160] view.scale=4" in lines[1]
    assert "speed" in slow_render_hint(slow, 0.05, 0.6, 1.0, (120, 160), 4.0, "fast")[1]


def test_window_scales_the_scene_and_draws_the_same_lines_alike() -> None:
    window = TeachingWindow("test", scale=2.0)
    window.open()
    try:
        frame = np.zeros((30, 40, 3), np.uint8)
        frame[:, 20:] = (200, 40, 10)  # right half coloured
        window.ensure(frame.shape[:2], hud_line_count=2)
        window.set_frame(frame)
        lines = [("step 1", (235, 235, 235)), ("step 1", (90, 220, 110))]
        window.draw(lines)
        first = pygame.surfarray.array3d(window.screen).copy()
        window.draw(lines)  # from the cache of rendered lines this time
        assert np.array_equal(pygame.surfarray.array3d(window.screen), first)
        assert window.screen.get_width() == 80 + PANEL_WIDTH and window.frame_size == (30, 40)
        image = first.transpose(1, 0, 2)
        assert np.array_equal(image[30, 70], (200, 40, 10)) and not image[30, 10].any()
    finally:
        window.close()
