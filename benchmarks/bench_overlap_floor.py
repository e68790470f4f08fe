"""Many seeds with ``overlap=true`` beside the envs' own pace, timed in alternating chunks.

    python benchmarks/bench_overlap_floor.py --seeds 16 --steps 3000 --repeats 3 --method d_coach
    python benchmarks/bench_overlap_floor.py --seeds 16 --steps 3000 --repeats 3 --method bd_coach

On a shared machine the speed of a core drifts by tens of percent within minutes, so
loops timed one after the other (``bench_seeds.py``'s phases) compare only as well as
the drift allows. Here three loops of the same ``N`` seeds live side by side and take
turns, ``--chunk`` steps each, so that every drift touches all three alike:

* ``bare``: the batched env with the teacher transform, random actions
  (``bench_seeds.py``'s bare loop; its episodes all run to the time-out);
* ``overlap``: the training, ``VectorizedSteps(overlap=True)``: the envs and their
  oracles in a worker process, the stacked updates here (``--no-overlap``: in this
  process, the loop of ``overlap=false``);
* ``replay``: fresh envs of the same seeds stepping, after each chunk of the training,
  the actions the training's policies took in it. They go through exactly the
  training's states, contacts and resets (every observation is checked equal), so this
  is the envs' own pace under the learning policies: what the training's step would
  cost if its updates were hidden completely.
* with ``--against KEY=VALUE ...``, also ``against``: the same training with these
  overrides on top of ``--set`` (e.g. ``--set update_threads=2 --against
  update_threads=1``), taking its turns beside the others; its final state is checked
  equal to the training's where the overrides do not change the arithmetic;
* with ``--stock-reset``, also ``stock reset``: the same replay on envs that reset with
  Meta-World's own ``reset`` instead of :class:`~torchrl_coach.envs.metaworld_lean.LeanReset`
  (through the same states: both are checked equal), so that what the lean reset saves on
  the training's stream of episodes is measured beside the rest.

The worker of ``overlap`` waits idle while the other two loops run. Prints each
repetition's ms per step of the ``N`` seeds and the ratios, then the median and range.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import torch
from bench_seeds import config, load, same_state, spread
from torchrl._utils import timeit
from tqdm import tqdm

from torchrl_coach.runs.many_seeds import VectorizedSteps, build_vectorized_run


class Bare:
    """The batched envs + teacher stepped with random actions."""

    def __init__(self, cfg) -> None:
        self.run = build_vectorized_run(cfg)
        self.env = self.run.env
        self.td = self.env.reset()
        self.episodes = 0
        self.steps(1)  # as the training's first step, not timed

    def steps(self, n: int) -> float:
        spec, td = self.env.action_spec, self.td
        start = time.perf_counter()
        for _ in range(n):
            td["action"] = spec.rand()
            data, td = self.env.step_and_maybe_reset(td)
            self.episodes += int(data["next", "done"].sum())
        self.td = td
        return time.perf_counter() - start


class Training:
    """The many-seeds training's steps; records each step's actions and next observations."""

    def __init__(self, cfg, total: int, overlap: bool, threads: int = 1) -> None:
        self.threads = threads
        self.run = build_vectorized_run(cfg)
        self.driver = VectorizedSteps(
            self.run, total + 1, overlap=overlap, envs_in_process=int(cfg.envs_in_process)
        )
        self.it = iter(self.driver)
        data, _ = next(self.it)  # the reset and the first step (the worker's start): not timed
        self.first = (data["action"].clone(), data["next", "observation"].clone())
        self.episodes = 0

    def steps(self, n: int) -> tuple[float, list[torch.Tensor], list[torch.Tensor]]:
        actions, observations = [], []
        torch.set_num_threads(self.threads)
        start = time.perf_counter()
        for _ in range(n):
            data, _ = next(self.it)
            self.episodes += int(data["next", "done"].sum())
            # two copies of a few hundred bytes: microseconds of a step of milliseconds
            actions.append(data["action"].clone())
            observations.append(data["next", "observation"].clone())
        elapsed = time.perf_counter() - start
        torch.set_num_threads(1)
        return elapsed, actions, observations

    def close(self) -> None:
        self.driver.shutdown()
        self.run.close()


class Replay:
    """Fresh envs of the same seeds (with the teacher transform) stepping recorded actions."""

    def __init__(
        self, cfg, first: tuple[torch.Tensor, torch.Tensor], stock_reset: bool = False
    ) -> None:
        self.run = build_vectorized_run(cfg)
        self.env = self.run.env
        if stock_reset:  # the class' reset and reset_model again, over LeanReset's
            for sub_env in self.env.base_env.envs:
                del sub_env._env.reset, sub_env._env.reset_model
        self.td = self.env.reset()
        self.equal = True
        self.steps([first[0]], [first[1]])

    def steps(self, actions: list[torch.Tensor], observations: list[torch.Tensor]) -> float:
        td, nexts = self.td, []
        start = time.perf_counter()
        for action in actions:
            td["action"] = action
            data, td = self.env.step_and_maybe_reset(td)
            nexts.append(data["next", "observation"].clone())
        elapsed = time.perf_counter() - start
        self.td = td
        self.equal &= all(map(torch.equal, nexts, observations))
        return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--steps", type=int, default=3000, help="steps per seed")
    parser.add_argument("--chunk", type=int, default=250, help="steps of each turn")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--method", default="bd_coach", choices=("bd_coach", "d_coach"))
    parser.add_argument("--no-overlap", action="store_true", help="the one-process loop instead")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads of the training's updates"
    )
    parser.add_argument(
        "--stock-reset", action="store_true", help="also replay with Meta-World's own reset"
    )
    parser.add_argument(
        "--set", nargs="*", default=[], help="config overrides, e.g. teacher.alpha=0.4"
    )
    parser.add_argument(
        "--against", nargs="*", default=[], help="also the training with these overrides"
    )
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    name = "train" if args.no_overlap else "overlap"
    overrides = [f"method={args.method}", f"num_seeds={args.seeds}", "seed=0", *args.set]
    cfg = config(*overrides)
    print(
        f"cores: {os.cpu_count()} | method: {args.method} | {args.seeds} seeds | "
        f"{args.steps} steps in turns of {args.chunk} | {name} | {args.threads} torch "
        f"thread(s) for the updates | teacher: "
        f"oracle_action={cfg.teacher.oracle_action} alpha={cfg.teacher.alpha} | "
        f"overrides: {args.set} | load avg: {load()}",
        flush=True,
    )
    ms = 1e3 / args.steps
    table: dict[str, list[float]] = {}
    for rep in range(args.repeats):
        timeit.reset()
        bare = Bare(cfg)
        training = Training(cfg, args.steps, overlap=not args.no_overlap, threads=args.threads)
        replay = Replay(cfg, training.first)
        stock = Replay(cfg, training.first, stock_reset=True) if args.stock_reset else None
        against = (
            Training(config(*overrides, *args.against), args.steps, not args.no_overlap)
            if args.against
            else None
        )
        # bare and replay keep torch's thread count: closing a batched env raises it
        torch.set_num_threads(1)
        extra = (*(("stock reset",) if stock else ()), *(("against",) if against else ()))
        totals = dict.fromkeys(("bare", name, "replay", *extra), 0.0)
        turns = range(0, args.steps, args.chunk)
        # a bar on a terminal only (disable=None), so that a redirected output stays the table
        for start in tqdm(turns, desc=f"rep {rep + 1}", unit="turn", disable=None, leave=False):
            n = min(args.chunk, args.steps - start)
            totals["bare"] += bare.steps(n)
            seconds, actions, observations = training.steps(n)
            totals[name] += seconds
            totals["replay"] += replay.steps(actions, observations)
            if stock is not None:
                totals["stock reset"] += stock.steps(actions, observations)
            if against is not None:
                totals["against"] += against.steps(n)[0]
        if against is not None:
            same = same_state(training.run.updater, against.run.updater)
            against.close()
        training.close()
        for loop in (bare, replay, stock):
            if loop is not None:
                loop.run.close()
        torch.set_num_threads(1)
        per_step = {k: v * ms for k, v in totals.items()}
        ratios = {
            f"{name} / bare": totals[name] / totals["bare"],
            f"{name} / replay": totals[name] / totals["replay"],
            "replay / bare": totals["replay"] / totals["bare"],
        }
        if stock is not None:
            ratios["stock reset / replay"] = totals["stock reset"] / totals["replay"]
        if against is not None:
            ratios[f"against / {name}"] = totals["against"] / totals[name]
        for k, v in {**per_step, **ratios}.items():
            table.setdefault(k, []).append(v)
        print(
            f"rep {rep + 1}: bare {per_step['bare']:6.2f} ms/step ({bare.episodes} ep)  "
            f"{name} {per_step[name]:6.2f} ({training.episodes} ep)  replay "
            f"{per_step['replay']:6.2f} (states equal: {replay.equal})  "
            + (
                f"stock reset {per_step['stock reset']:6.2f} (states equal: {stock.equal})  "
                if stock is not None
                else ""
            )
            + (
                f"against {per_step['against']:6.2f} (final state equal: {same})  "
                if against is not None
                else ""
            )
            + "| "
            + "  ".join(f"{k} {v:4.2f}" for k, v in ratios.items())
            + f"  | load avg {load()}",
            flush=True,
        )
    print(f"\nwhere the last {name} phase's time went in this process (ms per call / total s):")
    totals, per_call = timeit.todict(percall=False), timeit.todict(percall=True)
    for key in sorted(k for k in totals if totals[k] > 0):
        print(f"  {key:28s} {per_call[key] * 1e3:8.3f} ms/call  {totals[key]:8.2f} s")
    print(f"\nmedian [min-max] over {args.repeats} repetitions; load avg now {load()}")
    for k, values in table.items():
        print(f"  {k:18s} {spread(values)}")


if __name__ == "__main__":
    main()
