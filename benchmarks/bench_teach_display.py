"""The teaching window on a real X display: render and draw times per MuJoCo GL backend and size.

    python benchmarks/bench_teach_display.py                       # starts its own Xvfb
    python benchmarks/bench_teach_display.py --backends glfw egl --sizes 240x320 480x640
    DISPLAY=:0 python benchmarks/bench_teach_display.py            # on your own screen

Each backend runs in a process of its own (MuJoCo reads ``MUJOCO_GL`` at import):
KUKA push-box steps with random actions, and every step is rendered, drawn into
the teaching window (:class:`~torchrl_coach.teaching.display.TeachingWindow`,
``scale`` bringing small renders up to 480 x 640) and flipped, as in a session.
Every few frames the window's pixels are read back from the X server and
compared with the render: ``shown`` counts the reads that held the frame just
drawn (a frozen window shows 0). ``full`` and ``fast`` are the ``view.quality``
settings (:func:`~torchrl_coach.teaching.display.apply_render_quality`). Reported: median and p90 render time, draw
time (blit, scale, HUD text, flip), and the share of a 50 ms KUKA frame they take;
``cpu ms`` is the process's CPU time per render (all its threads: Mesa's llvmpipe
renders on several), which a loaded machine inflates less than the wall time.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHOWN_AT = (480, 640)  # the window's scene size: small renders are scaled up to it


def worker(backend: str, size: tuple[int, int], quality: str, frames: int) -> dict:
    import numpy as np
    import pygame
    from torchrl.envs.utils import step_mdp

    from torchrl_coach.envs.kuka import make_kuka_env
    from torchrl_coach.gl_backend import active_backend
    from torchrl_coach.teaching.display import TeachingWindow, apply_render_quality
    from torchrl_coach.teaching.x11 import grab_window

    h, w = size
    env = make_kuka_env("kuka-push-box", seed=0, render_mode="rgb_array", render_size=size)
    apply_render_quality(env, quality)
    window = TeachingWindow("bench", scale=SHOWN_AT[0] / h)
    window.open()
    td = env.reset()
    lines = [(f"line {i} of the heads-up display", (200, 200, 200)) for i in range(24)]
    renders, cpu, draws, shown, checks = [], [], [], 0, 0
    for i in range(frames):
        td = step_mdp(env.rand_step(td))
        start, start_cpu = time.perf_counter(), time.process_time()
        frame = env.render()
        renders.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
        start = time.perf_counter()
        window.ensure(frame.shape[:2], len(lines))
        window.set_frame(frame)
        window.draw(lines)
        pygame.event.pump()
        draws.append(time.perf_counter() - start)
        if i % 10 == 9:
            time.sleep(0.02)
            grabbed = grab_window(os.environ["DISPLAY"], pygame.display.get_wm_info()["window"])
            sh, sw = window.scene_rect[1], window.scene_rect[0]
            expected = pygame.surfarray.array3d(window.screen).transpose(1, 0, 2)[:sh, :sw]
            checks += 1
            shown += int(np.array_equal(grabbed[:sh, :sw], expected))
    env.close()
    window.close()
    return {
        "backend": active_backend(),
        "size": f"{h}x{w}",
        "quality": quality,
        "render_ms": [1e3 * t for t in sorted(renders)],
        "render_cpu_ms": [1e3 * t for t in sorted(cpu)],
        "draw_ms": [1e3 * t for t in sorted(draws)],
        "shown": f"{shown}/{checks}",
    }


def _quantile(values: list[float], q: float) -> float:
    return values[min(len(values) - 1, int(q * len(values)))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--backends", nargs="+", default=["glfw", "egl", "osmesa"])
    parser.add_argument("--sizes", nargs="+", default=["120x160", "240x320", "360x480", "480x640"])
    parser.add_argument("--qualities", nargs="+", default=["full", "fast"])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        h, w = (int(n) for n in args.worker[1].split("x"))
        result = worker(args.worker[0], (h, w), args.worker[2], args.frames)
        print("RESULT " + json.dumps(result))
        return

    from torchrl_coach.teaching.x11 import start_xvfb

    # SIGTERM ends the run through the finally below, which stops the X server it started.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    xvfb = None
    env = dict(os.environ)
    if not env.get("DISPLAY"):
        xvfb = start_xvfb()
        env["DISPLAY"] = xvfb.display
    env.pop("SDL_VIDEODRIVER", None)
    env.pop("PYOPENGL_PLATFORM", None)
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    print(f"display {env['DISPLAY']}; {args.frames} frames each; budget 50 ms per KUKA frame")
    print(
        f"{'backend':8} {'render':>8} {'quality':7} {'render ms':>16} {'cpu ms':>7} {'draw ms':>14} "
        f"{'of 50 ms':>9} shown"
    )
    try:
        for size, quality, backend in itertools.product(args.sizes, args.qualities, args.backends):
            cmd = [sys.executable, __file__, "--frames", str(args.frames)]
            proc = subprocess.run(
                [*cmd, "--worker", backend, size, quality],
                env={**env, "MUJOCO_GL": backend},
                capture_output=True,
                text=True,
                timeout=600,
            )
            line = [s for s in proc.stdout.splitlines() if s.startswith("RESULT ")]
            if proc.returncode != 0 or not line:
                tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
                print(f"{backend:8} {size:>8} {quality:7}  failed (exit {proc.returncode}): {tail}")
                continue
            r = json.loads(line[0][7:])
            render, draw = r["render_ms"], r["draw_ms"]
            share = (_quantile(render, 0.5) + _quantile(draw, 0.5)) / 50.0
            print(
                f"{r['backend']:8} {size:>8} {quality:7} {_quantile(render, 0.5):7.1f} "
                f"p90 {_quantile(render, 0.9):5.1f} {_quantile(r['render_cpu_ms'], 0.5):7.1f} "
                f"{_quantile(draw, 0.5):5.1f} "
                f"p90 {_quantile(draw, 0.9):4.1f} {share:8.0%} {r['shown']}",
                flush=True,
            )
    finally:
        if xvfb is not None:
            xvfb.stop()


if __name__ == "__main__":
    main()
