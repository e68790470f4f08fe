"""Whole-process wall time of the default recipe beside the bare Meta-World loop.

    python benchmarks/bench_recipe.py --steps 10000 --repeats 3

Each repetition runs, one after the other, as fresh processes (imports included):

* ``bare``: Meta-World's own env stepped ``--steps`` times with its scripted
  policy (``bench_training_loop.bare_loop``), no TorchRL, no learning;
* ``recipe``: ``python recipes/train.py total_steps=<steps>`` with the default
  config (BD-COACH, plate-slide, the thesis' teacher, an evaluation of 5
  episodes every 2500 steps, checkpoints, ``overlap=auto`` and ``eval_worker=auto``:
  the env and the evaluations in processes of their own where this one may use 2
  cores), its CSV logs in a temporary folder;
* ``eval_worker=false``: the same with the evaluations in the training's process;
* ``one process``: ``overlap=false eval_worker=false``, env and evaluations in the
  training's process;
* with ``--torchrl-collector``, also ``recipe, torchrl collector``: the same with
  ``collector=torchrl`` (TorchRL's ``Collector`` drives the steps instead of the loop's
  own in-process stepping, the same training);
* with ``--method d_coach``, D-COACH instead.

Prints each process' seconds, its ratio to the bare process of the same
repetition, and the median and range over the repetitions.

With ``--breakdown``, each repetition also runs the default recipe once more
through a wrapper that times its parts: importing torch, TorchRL and the library
(``torchrl_coach.runs.experiment``; Hydra's imports fall in the rest), the
env worker's start (``TrainingSteps``), the evaluations made in the process
(``evaluate``) or waited for (``EvaluationWorker.result``), and the loop's own
``overlap/*`` sections (act, teacher, updates, waiting for the env), so that what is left
of the process is the rest of the loop and the set-up.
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

# The recipe in this process, its parts timed with torchrl's timeit; printed as one line of
# "name=seconds" pairs that main() parses.
BREAKDOWN = """
import runpy, sys, time
start = time.perf_counter()
import torchrl_coach.runs.experiment as experiment
import torchrl_coach.runs.evaluations as evaluations
from torchrl._utils import timeit
imports = time.perf_counter() - start
for owner, name in (
    (experiment, "TrainingSteps"),
    (evaluations, "evaluate"),
    (evaluations.EvaluationWorker, "result"),
):
    def timed(*args, _f=getattr(owner, name), _name=name, **kwargs):
        with timeit("recipe/" + _name):
            return _f(*args, **kwargs)
    setattr(owner, name, timed)
sys.argv = ["recipes/train.py", *{args!r}]
try:
    runpy.run_path("recipes/train.py", run_name="__main__")
except SystemExit:
    pass
parts = {{"imports": imports, **timeit.todict(percall=False)}}
parts["process"] = time.perf_counter() - start
print("BREAKDOWN " + " ".join(f"{{k}}={{v:.3f}}" for k, v in parts.items()))
"""


def breakdown(args: list[str], env: dict[str, str]) -> dict[str, float]:
    """Seconds of each timed part of one recipe process (see the module's docstring)."""
    out = subprocess.run(
        [sys.executable, "-c", BREAKDOWN.format(args=args)],
        check=True,
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    ).stdout
    line = next(x for x in out.splitlines() if x.startswith("BREAKDOWN "))
    return {k: float(v) for k, v in (kv.split("=") for kv in line.split()[1:])}


def timed(cmd: list[str], env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--method", default="bd_coach")
    parser.add_argument("--breakdown", action="store_true")
    parser.add_argument("--torchrl-collector", action="store_true")
    args = parser.parse_args()
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    here = str(Path(__file__).resolve().parent)
    bare = [sys.executable, "-c", BARE.format(here=here, steps=args.steps)]
    print(
        f"steps: {args.steps} | method: {args.method} | cores: {os.cpu_count()} "
        f"(this process may use {len(os.sched_getaffinity(0))}) | "
        f"load avg: {' '.join(f'{x:.1f}' for x in os.getloadavg())}",
        flush=True,
    )
    parts: dict[str, list[float]] = {}
    variants = {
        "recipe": [],
        "eval_worker=false": ["eval_worker=false"],
        "one process": ["overlap=false", "eval_worker=false"],
    }
    if args.torchrl_collector:
        variants["recipe, torchrl collector"] = ["collector=torchrl"]
    ratios: dict[str, list[float]] = {k: [] for k in variants}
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
            times = {
                name: timed([*recipe[:-1], *extra, f"hydra.run.dir={tmp}/{i}"], env)
                for i, (name, extra) in enumerate(variants.items())
            }
            if args.breakdown:
                timed_parts = breakdown([*recipe[2:-1], f"hydra.run.dir={tmp}/breakdown"], env)
                for key, value in timed_parts.items():
                    parts.setdefault(key, []).append(value)
                print(
                    f"rep {rep + 1} breakdown (the default recipe), s: "
                    + "  ".join(f"{k} {v:.1f}" for k, v in timed_parts.items()),
                    flush=True,
                )
        seconds["bare"].append(t_bare)
        for key, t in times.items():
            seconds[key].append(t)
            ratios[key].append(t / t_bare)
        print(
            f"rep {rep + 1}: bare {t_bare:.1f} s  "
            + "  ".join(f"{k} {t:.1f} s ({t / t_bare:.2f}x)" for k, t in times.items())
            + f"  | load avg {' '.join(f'{x:.1f}' for x in os.getloadavg())}",
            flush=True,
        )
    print("\nmedian [min-max] over the repetitions:")
    for key, values in seconds.items():
        line = (
            f"  {key:27s} {statistics.median(values):7.1f} s [{min(values):.1f}-{max(values):.1f}]"
        )
        if key in ratios:
            r = ratios[key]
            line += f"   {statistics.median(r):.2f}x [{min(r):.2f}-{max(r):.2f}]"
        print(line)
    if parts:
        print("\nthe default recipe, where the process' seconds went, median [min-max]:")
        for key, values in parts.items():
            print(
                f"  {key:26s} {statistics.median(values):6.1f} [{min(values):.1f}-{max(values):.1f}]"
            )
        rest = [
            p - sum(v[i] for k, v in parts.items() if k != "process")
            for i, p in enumerate(parts["process"])
        ]
        print(
            f"  {'the rest':26s} {statistics.median(rest):6.1f} [{min(rest):.1f}-{max(rest):.1f}]"
        )


if __name__ == "__main__":
    main()
