"""Wall time of N seeds trained in one process, beside the bare environment loop.

    python benchmarks/bench_seeds.py --seeds 16 --steps 3000 --repeats 3
    python benchmarks/bench_seeds.py --seeds 16 --method d_coach
    python benchmarks/bench_seeds.py --seeds 16 --set teacher.alpha=0.4   # fewer corrections
    python benchmarks/bench_seeds.py --seeds 1 5 --method hg_dagger --plain

For each repetition and each N, one after the other in this process (so that
a change of the machine's load touches all of them alike):

* ``bare``: the same batched env of N Meta-World envs (the config's ``batched_env``:
  one ``MetaWorldBatchEnv`` by default, ``--set batched_env=serial`` for TorchRL's
  ``SerialEnv``) with the same teacher transform (the oracle is queried at every
  step), stepped with random actions; no network, no learning. This is the floor any
  training loop pays.
* ``train``: the recipe's many-seeds steps
  (:class:`~torchrl_coach.runs.many_seeds.VectorizedSteps`: the stacked
  policy acts, the envs step, the stacked updater updates), no evaluation.
* ``overlap``: the same with ``overlap=true``: the envs and their oracles in
  a worker process, the updates of the same step here (needs a free second
  core to be faster).
* with ``--bare-oracle`` also the bare loop with the oracle acting: its episodes
  end at success, so its envs reset as often as those of a policy that has
  learned the task (a Meta-World reset costs tens of env steps), where the
  random actions' episodes all run to the time-out;
* with ``--parallel`` also the bare loop through a TorchRL ``ParallelEnv``
  (one process per env: slower than ``SerialEnv`` on 2 cores);
* with ``--plain`` and N = 1 also the single-run recipe's loop (collector +
  ``CoachUpdater``, or HG-DAgger's updater).

With ``--method hg_dagger`` the bare loop is D-COACH's env, whose teacher transform
queries the oracle at every step as HG-DAgger's teacher does in its acting policy, and
there is no ``overlap`` phase (HG-DAgger does not run with it).

The teacher is the config's (the thesis': ``teacher.oracle_action=raw``,
which corrects about 85 % of the first 3000 steps). Each phase builds its run
afresh and is timed from its second step (the first includes the envs'
reset and, with overlap, the worker's). Every line states the load average;
the summary gives the median and the range over the repetitions.
``torchrl._utils.timeit`` shows where the last ``train`` phase's time went.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

import torch
from hydra import compose, initialize_config_dir
from torchrl._utils import timeit

from torchrl_coach.runs.experiment import build_run, make_collector
from torchrl_coach.runs.many_seeds import VectorizedSteps, build_vectorized_run

CONFIGS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs")


def config(*overrides: str):
    with initialize_config_dir(os.path.abspath(CONFIGS), version_base="1.3"):
        return compose("train", overrides=list(overrides))


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def bare(cfg, steps: int, actor: str = "random") -> tuple[float, int]:
    """Seconds for ``steps`` steps of the batched envs + teacher, random actions (or, with
    ``actor="oracle"``, the oracle's action clipped to the action box); and how many
    episodes ended (each one a Meta-World reset)."""
    run = build_vectorized_run(cfg)
    env, spec = run.env, run.env.action_spec
    if actor == "oracle":
        oracle = run.teacher.oracle
        low, high = spec.space.low, spec.space.high

        def act(td):
            return oracle.action(td).clamp(low, high)
    else:

        def act(td):
            return spec.rand()

    td = env.reset()
    td["action"] = act(td)
    _, td = env.step_and_maybe_reset(td)
    episodes = 0
    start = time.perf_counter()
    for _ in range(steps):
        td["action"] = act(td)
        data, td = env.step_and_maybe_reset(td)
        episodes += int(data["next", "done"].sum())
    elapsed = time.perf_counter() - start
    run.close()
    return elapsed, episodes


def train(cfg, steps: int, overlap: bool) -> tuple[float, dict[str, float]]:
    """Seconds for ``steps`` steps of many-seeds training; and what share of the
    seed-steps were corrected and made a batch update, and how many episodes ended
    (a policy that succeeds ends its episodes early, so its envs reset more often than
    the bare loop's)."""
    run = build_vectorized_run(cfg)
    driver = VectorizedSteps(run, steps + 1, overlap=overlap)
    it = iter(driver)
    next(it)
    timeit.reset()
    episodes = 0
    start = time.perf_counter()
    for data, _ in it:
        episodes += int(data["next", "done"].sum())
    elapsed = time.perf_counter() - start
    driver.shutdown()
    run.close()
    counts, seed_steps = run.updater.counts, len(run.seeds) * (steps + 1)
    batch = counts["policy_batch"] if "policy_batch" in counts else counts["updates"]  # HG-DAgger
    shares = {
        "corrected": float(counts["corrections"].sum()) / seed_steps,
        "batch": float(batch.sum()) / seed_steps,
        "episodes": episodes,
    }
    return elapsed, shares


def plain(cfg, steps: int) -> float:
    """Seconds for ``steps`` steps of the single-run loop of ``recipes/train.py``."""
    run = build_run(cfg)
    collector = make_collector(run, steps)
    start = time.perf_counter()
    for data in collector:
        run.updater.step(data)
    elapsed = time.perf_counter() - start
    collector.shutdown()
    return elapsed


def state_tensors(state: object) -> list[torch.Tensor]:
    """Every tensor and number of an updater's ``state_dict()``, in order (networks, Adam
    moments and steps, buffers and their generators, counters), for comparing two
    trainings bit for bit; strings (the method's name) are names, not state."""
    if isinstance(state, str) or state is None:
        return []
    if isinstance(state, torch.Tensor):
        return [state]
    if isinstance(state, dict):
        return [t for v in state.values() for t in state_tensors(v)]
    if isinstance(state, list | tuple):
        return [t for v in state for t in state_tensors(v)]
    return [torch.as_tensor(state)]


def same_state(a: object, b: object) -> bool:
    """Whether two updaters' ``state_dict()`` hold the same tensors, bit for bit."""
    x, y = state_tensors(a.state_dict()), state_tensors(b.state_dict())
    return len(x) == len(y) and all(map(torch.equal, x, y))


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.2f} [{min(values):.2f}-{max(values):.2f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[16])
    parser.add_argument("--steps", type=int, default=3000, help="steps per seed")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--method", default="bd_coach")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (config default 1)")
    parser.add_argument("--no-serial", action="store_true", help="skip the one-process training")
    parser.add_argument("--no-overlap", action="store_true", help="skip overlap=true")
    parser.add_argument("--plain", action="store_true", help="N = 1: also the single-run loop")
    parser.add_argument("--parallel", action="store_true", help="also the bare ParallelEnv loop")
    parser.add_argument(
        "--bare-oracle",
        action="store_true",
        help="also the bare loop with the oracle acting (its episodes end at success and its "
        "envs reset, as a learned policy's do)",
    )
    parser.add_argument(
        "--set", nargs="*", default=[], help="config overrides, e.g. teacher.alpha=0.4"
    )
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    cfg0 = config(*args.set)
    print(
        f"cores: {os.cpu_count()} | torch threads: {args.threads} | method: {args.method} | "
        f"steps per seed: {args.steps} | repeats: {args.repeats} | teacher: "
        f"oracle_action={cfg0.teacher.oracle_action} alpha={cfg0.teacher.alpha} | "
        f"overrides: {args.set} | load avg: {load()}",
        flush=True,
    )
    no_overlap = args.no_overlap or args.method == "hg_dagger"
    drivers = [d for d, skip in (("train", args.no_serial), ("overlap", no_overlap)) if not skip]
    ratios: dict[tuple[int, str], list[float]] = {}
    per_step: dict[tuple[int, str], list[float]] = {}
    ms = 1e3 / args.steps
    for rep in range(args.repeats):
        for n in args.seeds:
            overrides = [f"method={args.method}", f"num_seeds={n}", "seed=0", *args.set]
            # Each phase at the same thread count (closing a batched env raises it).
            torch.set_num_threads(args.threads)
            bare_method = "d_coach" if args.method == "hg_dagger" else args.method
            t_bare, bare_episodes = bare(
                config(f"method={bare_method}", *overrides[1:]), args.steps
            )
            per_step.setdefault((n, "bare"), []).append(t_bare * ms)
            line = f"rep {rep + 1} N={n:3d}  bare {t_bare * ms:7.2f} ms/step ({bare_episodes} ep)"
            if args.parallel:  # measured and dropped as the default: see docs/vectorized.md
                t_par, _ = bare(
                    config(f"method={bare_method}", *overrides[1:], "batched_env=parallel"),
                    args.steps,
                )
                line += f"  bare-parallel {t_par * ms:7.2f} ms/step"
            if args.bare_oracle:
                t_oracle, oracle_episodes = bare(
                    config(f"method={bare_method}", *overrides[1:]), args.steps, actor="oracle"
                )
                per_step.setdefault((n, "bare-oracle"), []).append(t_oracle * ms)
                line += f"  bare-oracle {t_oracle * ms:7.2f} ms/step ({oracle_episodes} ep)"
            for name in drivers:
                torch.set_num_threads(args.threads)
                t, shares = train(config(*overrides), args.steps, overlap=name == "overlap")
                ratios.setdefault((n, name), []).append(t / t_bare)
                per_step.setdefault((n, name), []).append(t * ms)
                line += (
                    f"  {name} {t * ms:7.2f} ms/step ({t / t_bare:4.2f}x, {shares['episodes']} ep)"
                )
            if args.plain and n == 1:
                torch.set_num_threads(args.threads)
                t_plain = plain(config(*overrides[:1], "seed=0", *args.set), args.steps)
                line += f"  plain single run {t_plain * ms:7.2f} ms/step ({t_plain / t_bare:4.2f}x)"
            if drivers:
                line += (
                    f"  corrected {shares['corrected']:.0%}, batch updates {shares['batch']:.0%}"
                    " of seed-steps"
                )
            print(line + f"  | load avg {load()}", flush=True)
    if drivers:
        print(
            f"\nwhere the last {drivers[-1]} phase's time went in this process "
            f"(N={args.seeds[-1]}, ms per call / total s):"
        )
        totals, per_call = timeit.todict(percall=False), timeit.todict(percall=True)
        for name in sorted(totals):
            print(f"  {name:28s} {per_call[name] * 1e3:8.3f} ms/call  {totals[name]:8.2f} s")
    print(f"\nmedian [min-max] over {args.repeats} repetitions; load avg now {load()}")
    if args.bare_oracle:
        for n in args.seeds:
            print(f"N={n}: bare-oracle {spread(per_step[(n, 'bare-oracle')])} ms/step")
    print("| N | bare (ms/step) |" + "".join(f" {d} (ms/step) | {d} / bare |" for d in drivers))
    print("|---|---|" + "---|---|" * len(drivers))
    for n in args.seeds:
        cells = [spread(per_step[(n, "bare")])]
        for d in drivers:
            cells += [spread(per_step[(n, d)]), spread(ratios[(n, d)])]
        print(f"| {n} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
