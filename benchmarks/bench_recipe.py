"""Whole-process wall time of the default recipe beside the bare Meta-World loop.

    python benchmarks/bench_recipe.py --steps 10000 --repeats 3

Each repetition runs, one after the other, as fresh processes (imports included):

* ``bare``: Meta-World's own env stepped ``--steps`` times with its scripted
  policy (``bench_training_loop.bare_loop``), no TorchRL, no learning;
* ``recipe``: ``python recipes/train.py total_steps=<steps>`` with the default
  config (BD-COACH, plate-slide, the thesis' teacher, an evaluation of 5
  episodes every 2500 steps, checkpoints), its CSV logs in a temporary folder;
* ``recipe, overlap``: the same with ``overlap=true``;
* with ``--method d_coach``, D-COACH instead.

Prints each process' seconds, its ratio to the bare process of the same
repetition, and the median and range over the repetitions.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BARE = """
import sys
sys.path.insert(0, {here!r})
from bench_training_loop import bare_loop
loop = bare_loop("plate-slide", 0)
for _ in range({steps}):
    next(loop)
"""


def timed(cmd: list[str], env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--method", default="bd_coach")
    args = parser.parse_args()
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    here = str(Path(__file__).resolve().parent)
    bare = [sys.executable, "-c", BARE.format(here=here, steps=args.steps)]
    print(
        f"steps: {args.steps} | method: {args.method} | cores: {os.cpu_count()} | "
        f"load avg: {' '.join(f'{x:.1f}' for x in os.getloadavg())}",
        flush=True,
    )
    ratios: dict[str, list[float]] = {"recipe": [], "recipe, overlap": []}
    seconds: dict[str, list[float]] = {"bare": [], **{k: [] for k in ratios}}
    for rep in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            recipe = [
                sys.executable,
                "recipes/train.py",
                f"method={args.method}",
                f"total_steps={args.steps}",
                "progress=false",
                f"hydra.run.dir={tmp}/run",
            ]
            t_bare = timed(bare, env)
            t_recipe = timed(recipe, env)
            t_overlap = timed([*recipe[:-1], "overlap=true", f"hydra.run.dir={tmp}/overlap"], env)
        for key, t in (("bare", t_bare), ("recipe", t_recipe), ("recipe, overlap", t_overlap)):
            seconds[key].append(t)
        ratios["recipe"].append(t_recipe / t_bare)
        ratios["recipe, overlap"].append(t_overlap / t_bare)
        print(
            f"rep {rep + 1}: bare {t_bare:.1f} s  recipe {t_recipe:.1f} s "
            f"({t_recipe / t_bare:.2f}x)  overlap {t_overlap:.1f} s ({t_overlap / t_bare:.2f}x)"
            f"  | load avg {' '.join(f'{x:.1f}' for x in os.getloadavg())}",
            flush=True,
        )
    print("\nmedian [min-max] over the repetitions:")
    for key, values in seconds.items():
        line = (
            f"  {key:16s} {statistics.median(values):7.1f} s [{min(values):.1f}-{max(values):.1f}]"
        )
        if key in ratios:
            r = ratios[key]
            line += f"   {statistics.median(r):.2f}x [{min(r):.2f}-{max(r):.2f}]"
        print(line)


if __name__ == "__main__":
    main()
