"""Wall time of the same training in two source trees, side by side (before/after a change).

    git archive <old commit> | tar -x -C /tmp/old
    python benchmarks/bench_trees.py /tmp/old . --repeats 3 total_steps=3000
    python benchmarks/bench_trees.py /tmp/old . --repeats 2 num_seeds=16 total_steps=1000

Runs ``recipes/train.py <overrides>`` of each tree as a whole process (imports included), the
trees alternating within each repetition so that a change of the machine's load falls on both,
and prints every time, the ratio new/old per repetition and its median and range, with the load
average beside them. Each tree's own ``torchrl_coach`` is imported (``PYTHONPATH``).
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


def timed_run(tree: Path, overrides: list[str], run_dir: Path) -> float:
    env = {
        **os.environ,
        "PYTHONPATH": str(tree),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa"),
    }
    cmd = [sys.executable, str(tree / "recipes" / "train.py"), f"hydra.run.dir={run_dir}"]
    cmd += ["progress=false", *overrides]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: training failed\n{proc.stderr[-3000:]}")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("old", type=Path, help="the tree before the change")
    parser.add_argument("new", type=Path, help="the tree after the change")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("overrides", nargs="*", help="recipe overrides (key=value)")
    args = parser.parse_intermixed_args()  # overrides may follow --repeats
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}.")
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    for name, tree in trees.items():
        if not (tree / "recipes" / "train.py").is_file():
            parser.error(f"{name} tree {tree} has no recipes/train.py")
    print(f"overrides: {' '.join(args.overrides) or '(defaults)'}")
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            order = ("old", "new") if rep % 2 == 0 else ("new", "old")
            walls = {}
            for name in order:
                walls[name] = timed_run(trees[name], args.overrides, Path(tmp) / f"{name}{rep}")
            ratios.append(walls["new"] / walls["old"])
            load = os.getloadavg()[0]
            print(
                f"repeat {rep}: old {walls['old']:.1f} s, new {walls['new']:.1f} s, "
                f"new/old {ratios[-1]:.3f} (load average {load:.2f})",
                flush=True,
            )
    print(
        f"new/old: median {statistics.median(ratios):.3f}, "
        f"range {min(ratios):.3f}-{max(ratios):.3f} over {len(ratios)} repeats"
    )


if __name__ == "__main__":
    main()
