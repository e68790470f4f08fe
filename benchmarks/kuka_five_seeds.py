"""The table of many-seed KUKA runs in docs/kuka.md (*Five seeds each*), and how their final
policies fail.

    python benchmarks/kuka_five_seeds.py <many-seeds run folder> ...
    python benchmarks/kuka_five_seeds.py <run folders> --final-policies
    python benchmarks/kuka_five_seeds.py <run A> <run B> --difference

Per run folder (one ``num_seeds`` job), a Markdown row: corrections and their share of the
steps; mean success of the policy alone over each seed's last 5 evaluations, over all of
them, and over its last 5 evaluations within the correction budget (11000 on push-box, 5000
on park-box); the share of each seed's first and last 25 training (taught) episodes that
succeeded. Means over the seeds with 95 % bootstrap intervals (10000 resamples, seed 0).

``--final-policies`` runs each seed's saved policy alone on 5 fresh episodes (env seed
10000 + seed) and counts the failed episodes that end at a standstill: the pusher below
1 cm/s over their last 50 steps, and where the box ends in those episodes (on park-box:
how many end on the slot's row, y > 0.64 m, the row being at 0.66 m).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_coach.envs.kuka.env import STATE_FIELDS
from torchrl_coach.runs.experiment import load_policy, make_base_env
from torchrl_coach.runs.results import (
    bootstrap_difference,
    bootstrap_interval,
    find_runs,
    group_of,
    per_seed_final,
    read_scalars,
    run_config,
)

BUDGET = {"kuka-push-box": 11000, "kuka-park-box": 5000}
STATE = {name: i for i, name in enumerate(STATE_FIELDS)}


def interval(values: list[float], generator: torch.Generator) -> str:
    m, lo, hi = bootstrap_interval(values, 10000, generator)
    return f"{m:.2f} [{lo:.2f}, {hi:.2f}]"


def row(folder: Path, generator: torch.Generator) -> str:
    runs = find_runs([folder])
    seeds = [s for group in per_seed_final(runs).values() for s in group]
    task = str(run_config(runs[0]).env.name)
    within, first, last = [], [], []
    for run in runs:
        evals = read_scalars(run, "eval/")
        scores = [
            evals[s]["success_rate"]
            for s in sorted(evals)
            if "success_rate" in evals[s] and evals[s]["cumulative_corrections"] <= BUDGET[task]
        ][-5:]
        within.append(sum(scores) / len(scores) if scores else float("nan"))
        table = sorted(read_scalars(run, "episode/").items())
        episodes = [r["success"] for _, r in table if "success" in r]
        first.append(sum(episodes[:25]) / 25)
        last.append(sum(episodes[-25:]) / 25)
    corrections = sum(s["corrections"] for s in seeds) / len(seeds)
    steps = seeds[0]["step"]
    group = group_of(runs[0])
    cells = [
        task,
        group.method,
        group.condition,
        str(steps),
        f"{corrections:.0f} ({100 * corrections / steps:.0f} %)",
        interval([s["last"] for s in seeds], generator),
        interval([s["all"] for s in seeds], generator),
        interval(within, generator),
        f"{interval(first, generator)} / {interval(last, generator)}",
    ]
    return "| " + " | ".join(cells) + " |"


def final_policies(folder: Path) -> str:
    wins = fails = stalls = 0
    ends = []  # the box's last (x, y) in failed episodes
    for run in find_runs([folder]):
        policy, _, _ = load_policy(run)
        seed = int(run.name.split("_")[1])
        env = make_base_env(run_config(run), seed=10_000 + seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(5):
                rollout = env.rollout(env.max_episode_steps, policy, break_when_any_done=True)
                if bool(rollout["next", "success"].any()):
                    wins += 1
                    continue
                fails += 1
                state = rollout["next", "state"][-50:]
                speed = state[:, [STATE["ee_vx"], STATE["ee_vy"]]].norm(dim=-1).mean()
                stalls += bool(speed < 0.01)
                ends.append((float(state[-1, STATE["box_x"]]), float(state[-1, STATE["box_y"]])))
    text = f"{folder}: {wins} successes, {fails} failures, {stalls} of them at a standstill"
    if ends:
        xs, ys = zip(*ends)
        text += f"; box at their end: x {min(xs):.2f} to {max(xs):.2f} m, y {min(ys):.2f} to {max(ys):.2f} m"
        if str(run_config(folder).env.name) == "kuka-park-box":
            text += f", on the slot's row {sum(y > 0.64 for y in ys)}"
    return text


def difference(a: Path, b: Path, generator: torch.Generator) -> str:
    per_run = [
        [s for group in per_seed_final(find_runs([f])).values() for s in group] for f in (a, b)
    ]
    parts = []
    for key, label in (("last", "last 5 evaluations"), ("all", "all"), ("corrections", "corr.")):
        d, lo, hi = bootstrap_difference(
            *([s[key] for s in seeds] for seeds in per_run), 10000, generator
        )
        parts.append(f"{label} {d:.2f} [{lo:.2f}, {hi:.2f}]")
    return f"{a.name} minus {b.name}: " + ", ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="many-seeds run folders")
    parser.add_argument("--final-policies", action="store_true")
    parser.add_argument("--difference", action="store_true", help="two runs: A minus B")
    args = parser.parse_args()
    generator = torch.Generator().manual_seed(0)
    if args.difference:
        if len(args.runs) != 2:
            parser.error(f"--difference compares two run folders, got {len(args.runs)}")
        print(difference(*args.runs, generator))
        return
    for folder in args.runs:
        print(final_policies(folder) if args.final_policies else row(folder, generator))


if __name__ == "__main__":
    main()
