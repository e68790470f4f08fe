"""Whole recipe processes with the evaluations in a child process and in the training's.

    python benchmarks/bench_eval_worker.py --seeds 16 --method d_coach --steps 5000 --repeats 3
    python benchmarks/bench_eval_worker.py --seeds 1 --steps 10000 --repeats 3

Each repetition runs ``python recipes/train.py`` twice as fresh processes, one after the
other, with the defaults (``overlap=auto``, the thesis' teacher, an evaluation of 5
episodes every 2500 steps, checkpoints) and ``num_seeds``/``method``/``total_steps`` as
given: with ``eval_worker=true`` (the evaluations in a child process beside the training,
the default where the recipe may use 2 cores) and ``eval_worker=false``. Both runs log the
same rows (``tests/test_recipe.py``, ``tests/test_vectorized_steps.py``); the script checks
that their evaluation results are equal, and prints each process' seconds, the ratio
``false / true`` per repetition, and the median and range over the repetitions.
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
sys.path.insert(0, str(ROOT))

from torchrl_coach.runs.tracking import read_scalars  # noqa: E402


def run(args: argparse.Namespace, folder: Path, eval_worker: bool) -> float:
    cmd = [
        sys.executable,
        "recipes/train.py",
        f"method={args.method}",
        f"num_seeds={args.seeds}",
        f"total_steps={args.steps}",
        f"eval_worker={str(eval_worker).lower()}",
        "progress=false",
        f"hydra.run.dir={folder}",
    ]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    start = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def results(folder: Path, seeds: int) -> list:
    runs = [folder] if seeds == 1 else sorted(folder.glob("seed_*"))
    return [
        {step: {k: v for k, v in row.items() if k != "wall_time"} for step, row in table.items()}
        for table in (read_scalars(r, prefix="eval/") for r in runs)
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--method", default="bd_coach")
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(
        f"method: {args.method} | {args.seeds} seeds | {args.steps} steps | cores: "
        f"{os.cpu_count()} (this process may use {len(os.sched_getaffinity(0))}) | "
        f"load avg: {' '.join(f'{x:.1f}' for x in os.getloadavg())}",
        flush=True,
    )
    seconds: dict[bool, list[float]] = {True: [], False: []}
    ratios = []
    for rep in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            times = {w: run(args, Path(tmp) / str(w), w) for w in (True, False)}
            same = results(Path(tmp) / "True", args.seeds) == results(
                Path(tmp) / "False", args.seeds
            )
        for w, t in times.items():
            seconds[w].append(t)
        ratios.append(times[False] / times[True])
        print(
            f"rep {rep + 1}: eval_worker=true {times[True]:.1f} s  "
            f"eval_worker=false {times[False]:.1f} s  false / true {ratios[-1]:.2f}  "
            f"(evaluations equal: {same})  | load avg "
            f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}",
            flush=True,
        )
    print("\nmedian [min-max] over the repetitions:")
    for w, values in seconds.items():
        print(
            f"  eval_worker={str(w).lower():5s}  {statistics.median(values):7.1f} s "
            f"[{min(values):.1f}-{max(values):.1f}]"
        )
    print(
        f"  false / true       {statistics.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}]"
    )


if __name__ == "__main__":
    main()
