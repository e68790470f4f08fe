"""Success against time steps and against the teacher's effort, with 95 % bootstrap intervals.

    python recipes/compare.py runs20/ --out results/baselines_plate_slide
    python recipes/compare.py --grid results/grid/fig5_1 --out results/grid/fig5_1/fig5_1

Finds the runs under the folders as ``recipes/plot.py`` does (grouped by task, method and
condition), or with ``--grid`` the grid cells published under them (their ``<cell>_seeds.csv``,
see ``torchrl_coach/runs/grid.py``), and writes, per group:

* ``<out>_steps.csv``: at each evaluation step, the mean success rate across seeds and
  its 95 % bootstrap interval (percentile, ``--resamples`` resamples of the seeds);
* ``<out>_effort.csv``: success against the teacher's effort, ``eval/cumulative_corrections``
  (corrections for the COACH methods, expert labels for DAgger): at each effort level, each
  seed's success at its last evaluation within that effort (left out: seeds without an
  evaluation by then, and runs still short of their ``total_steps`` past their last effort;
  ``seeds`` counts the rest);
* ``<out>_summary.csv``: final success, and the effort and step at which each seed's
  success first reached ``--threshold`` (seeds that never did are counted apart);
* ``<out>_differences.csv``: for each two groups of a task one factor apart (the method, or
  one part of the condition such as e; a setting only one of two methods has, such as K
  beside COACH, is not a factor), A minus B in each seed's mean success over the
  evaluation steps both have, and in the effort at the last of them, with 95 % bootstrap
  intervals (each group's seeds resampled on their own); with ``--methods-at-own-settings``
  two methods are also compared where their own settings (e, K) differ;
* ``<out>.png/.pdf``: both curves, with the bands; the summary and the differences as
  Markdown tables;
* with ``--grid``, ``<out>_feedback.png/.pdf`` and ``.csv``: the percent of time steps with
  feedback per training episode against the episode (the thesis' Annex B), the mean over
  seeds with a band of one standard deviation, a trailing mean of ``--smooth`` episodes, drawn
  up to the last episode that half of a group's seeds reach (episodes end on success, so
  seeds differ in how many they have); the CSV holds every episode, unsmoothed.

With ``--taught-episodes N`` the success at each evaluation step is that of the last N
training episodes instead (the episodes the teacher corrected, as the thesis measures its
real-robot runs; :func:`~torchrl_coach.runs.results.taught_success_curve`).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from matplotlib.ticker import FuncFormatter, NullFormatter  # noqa: E402
from plot import LABEL, STYLE, finish_panel, save_with_figure_legend, selected_runs  # noqa: E402
from plot import draw as draw_curves  # noqa: E402

from torchrl_coach.runs.results import (  # noqa: E402
    Group,
    SeedCurve,
    bootstrap_difference,
    bootstrap_interval,
    find_runs,
    group_of,
    published_curves,
    published_seed_curves,
    resampling_stream,
    run_config,
    scalars,
    taught_success_curve,
    write_csv,
)

EFFORT_LEVELS = (500, 1000, 2000, 3000, 5000, 7500, 10000, 15000, 20000, 30000, 50000, 75000)


def per_seed_curves(
    runs: list[Path], taught_episodes: int | None = None
) -> dict[Group, list[SeedCurve]]:
    """Per group, per seed: ``(step, cumulative effort, success)`` at each evaluation.

    ``taught_episodes=N``: the success of the last N training episodes in place of the
    evaluation's.
    """
    out: dict[Group, list] = defaultdict(list)
    for run in runs:
        if taught_episodes is None:
            rows = scalars(run, prefix="eval/")
            curve = [
                (int(step), row["cumulative_corrections"], row["success_rate"])
                for step, row in sorted(rows.items())
                if "success_rate" in row and "cumulative_corrections" in row
            ]
        else:
            curve = taught_success_curve(run, taught_episodes)
        if curve:
            cfg = run_config(run)
            if curve[-1][0] < int(cfg.total_steps):  # unfinished: no claim past its last eval
                curve.append((curve[-1][0], math.inf, math.nan))
            out[group_of(run)].append(curve)
    return out


def first_reach(curve: list[tuple[int, float, float]], threshold: float):
    return next(((step, effort) for step, effort, s in curve if s >= threshold), None)


def stream(seed: int, *groups: Group) -> torch.Generator:
    """The resampling stream of one group (or one pair of groups), from ``--seed`` and the
    groups' names alone: a group's intervals stay the same when other groups are added."""
    return resampling_stream(seed, "|".join(f"{g.task}/{g.method}/{g.condition}" for g in groups))


def _setting_names(condition: str) -> set[str]:
    """The method's settings a condition names ("e", "K", "T", "p": its ``name=value`` parts)."""
    return {part.partition("=")[0] for part in condition.split(", ") if "=" in part}


def _without_own_settings(condition: str, shared: set[str]) -> list[str]:
    """The condition's parts less the ``name=value`` settings not in ``shared``."""
    return [p for p in condition.split(", ") if "=" not in p or p.partition("=")[0] in shared]


def one_factor_apart(a: Group, b: Group, own_settings: bool = False) -> str | None:
    """What differs between two groups of one task ("BD-COACH minus D-COACH", "e=0.01 minus
    e=0.1"), or None when they are not one factor apart.

    With ``own_settings`` two methods are compared at whatever settings each has (e, K, ...),
    when the rest of their conditions (observation, teacher) is the same: Figure 5.3 puts
    each method at its own best (e, K).
    """
    if a.task != b.task:
        return None
    if a.method != b.method:
        # Methods with different settings (COACH has no K, DAgger neither e nor K but T and p)
        # are one factor apart when the settings both have, and the rest, are the same.
        shared = (
            set() if own_settings else _setting_names(a.condition) & _setting_names(b.condition)
        )
        if _without_own_settings(a.condition, shared) != _without_own_settings(b.condition, shared):
            return None
        return f"{LABEL.get(a.method, a.method)} minus {LABEL.get(b.method, b.method)}"
    if a.condition == b.condition:
        return None  # the same group
    parts_a, parts_b = (g.condition.split(", ") for g in (a, b))
    if len(parts_a) == len(parts_b):
        apart = [(x, y) for x, y in zip(parts_a, parts_b) if x != y]
        return f"{apart[0][0]} minus {apart[0][1]}" if len(apart) == 1 else None
    # a setting named only where it is not the default ("epsilon 0.3", "no velocities")
    longer, shorter = (parts_a, parts_b) if len(parts_a) > len(parts_b) else (parts_b, parts_a)
    extra = [x for x in longer if x not in shorter]
    if (
        len(longer) != len(shorter) + 1
        or len(extra) != 1
        or [x for x in longer if x != extra[0]] != shorter
    ):
        return None
    return (
        f"with {extra[0]} minus without" if longer is parts_a else f"without {extra[0]} minus with"
    )


def differences(
    curves: dict[Group, list[SeedCurve]], resamples: int, seed: int, own_settings: bool = False
) -> list[dict]:
    """A minus B for each two groups one factor apart (see the module's docstring)."""
    rows = []
    for a, b in itertools.combinations(sorted(curves), 2):
        if (what := one_factor_apart(a, b, own_settings)) is None:
            continue
        seeds = [[[p for p in c if p[1] != math.inf] for c in curves[g]] for g in (a, b)]
        # only steps every seed of both evaluated: an unfinished run is compared where it ran
        common = set.intersection(*({p[0] for p in c} for c in seeds[0] + seeds[1]))
        if not common:
            continue
        last = max(common)
        row = {
            "task": a.task,
            "difference": what,
            "a_method": a.method,
            "a_condition": a.condition,
            "b_method": b.method,
            "b_condition": b.condition,
            "a_seeds": len(seeds[0]),
            "b_seeds": len(seeds[1]),
            "evaluations": len(common),
            "last_step": last,
        }
        per_seed = {
            "success_all_evals": [
                [sum(s for t, _, s in c if t in common) / len(common) for c in group]
                for group in seeds
            ],
            "effort_at_last_step": [
                [next(e for t, e, _ in c if t == last) for c in group] for group in seeds
            ],
        }
        g = stream(seed, a, b)
        for label, (values_a, values_b) in per_seed.items():
            d, lo, hi = bootstrap_difference(values_a, values_b, resamples, g)
            row.update({f"{label}_difference": d, f"{label}_low": lo, f"{label}_high": hi})
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="+", type=Path, help="folders holding run folders")
    parser.add_argument(
        "--grid",
        action="store_true",
        help="the roots hold published grid cells (results/grid), or are <cell>_seeds.csv files",
    )
    parser.add_argument("--out", type=Path, default=Path("figures/compare"))
    parser.add_argument(
        "--select", action="append", default=[], metavar="KEY=VALUE[,...]", help="as in plot.py"
    )
    parser.add_argument("--resamples", type=int, default=10000)
    parser.add_argument("--threshold", type=float, default=0.9)
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap resampling")
    parser.add_argument(
        "--smooth", type=int, default=10, help="--grid's feedback figure: trailing mean of episodes"
    )
    parser.add_argument(
        "--methods-at-own-settings",
        action="store_true",
        help="compare two methods also where their e and K differ (Figure 5.3: each at its best)",
    )
    parser.add_argument(
        "--taught-episodes",
        type=int,
        metavar="N",
        help="success of the last N training (taught) episodes instead of the evaluations'",
    )
    args = parser.parse_args()
    if args.taught_episodes is not None and args.taught_episodes < 1:
        parser.error(f"--taught-episodes must be >= 1, got {args.taught_episodes}.")
    if args.taught_episodes is not None and args.grid:
        parser.error("--taught-episodes reads the runs' episode logs; --grid has only evaluations")
    if args.smooth < 1:
        parser.error(f"--smooth must be >= 1 episode, got {args.smooth}.")
    if args.resamples < 1:
        parser.error(f"--resamples must be >= 1, got {args.resamples}.")
    if not 0.0 < args.threshold <= 1.0:
        parser.error(f"--threshold must lie in (0, 1], got {args.threshold}.")
    if args.grid:
        if args.select:
            parser.error("--select chooses run folders; with --grid give the cells' folders")
        wrong = [r for r in args.roots if not (r.is_dir() or r.name.endswith("_seeds.csv"))]
        if wrong:
            parser.error(f"with --grid give folders or <cell>_seeds.csv files, not {wrong[0]}")
        curves = published_seed_curves(args.roots)
    else:
        curves = per_seed_curves(
            selected_runs(parser, find_runs(args.roots), args.select, args.roots),
            args.taught_episodes,
        )
    if not curves:
        parser.error(f"no evaluated runs under {args.roots}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    name = args.out.name
    steps_rows, effort_rows, summary_rows = [], [], []
    for group, seeds in sorted(curves.items()):
        g = stream(args.seed, group)
        key = {"task": group.task, "method": group.method, "condition": group.condition}
        for step in sorted({p[0] for c in seeds for p in c}):
            values = [s for c in seeds for st, e, s in c if st == step and e != math.inf]
            m, lo, hi = bootstrap_interval(values, args.resamples, g)
            steps_rows.append(
                {**key, "step": step, "mean": m, "low": lo, "high": hi, "seeds": len(values)}
            )
        for level in EFFORT_LEVELS:
            values = []
            for c in seeds:
                within = [p for p in c if p[1] <= level]
                unfinished = c[-1][1] == math.inf  # the marker per_seed_curves appends
                if within and not (unfinished and len(within) == len(c) - 1 and level > c[-2][1]):
                    values.append(within[-1][2])
            if values:
                m, lo, hi = bootstrap_interval(values, args.resamples, g)
                effort_rows.append(
                    {**key, "effort": level, "mean": m, "low": lo, "high": hi, "seeds": len(values)}
                )
        seeds = [[p for p in c if p[1] != math.inf] for c in seeds]
        reached = [r for c in seeds if (r := first_reach(c, args.threshold)) is not None]
        final = [c[-1][2] for c in seeds]
        row = {**key, "seeds": len(seeds), "final_step": min(c[-1][0] for c in seeds)}
        for label, values in (
            ("final_success", final),
            ("final_effort", [c[-1][1] for c in seeds]),
            ("step_to_threshold", [float(r[0]) for r in reached]),
            ("effort_to_threshold", [float(r[1]) for r in reached]),
        ):
            m, lo, hi = bootstrap_interval(values, args.resamples, g) if values else (math.nan,) * 3
            row.update({f"{label}_mean": m, f"{label}_low": lo, f"{label}_high": hi})
        row["seeds_reaching_threshold"] = len(reached)
        summary_rows.append(row)
    difference_rows = differences(curves, args.resamples, args.seed, args.methods_at_own_settings)
    for suffix, rows in (
        ("_steps", steps_rows),
        ("_effort", effort_rows),
        ("_summary", summary_rows),
        ("_differences", difference_rows),
    ):
        path = args.out.with_name(name + suffix + ".csv")
        if not rows:  # no two groups one factor apart: no table, nor an older one
            path.unlink(missing_ok=True)
            continue
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(
                {k: f"{v:.4f}" if isinstance(v, float) else v for k, v in r.items()} for r in rows
            )
    what = (
        "success rate (%)"
        if args.taught_episodes is None
        else f"success, last {args.taught_episodes} taught episodes (%)"
    )
    draw(steps_rows, effort_rows, args.out, f"{what}\n95 % bootstrap band")
    if args.grid:
        draw_feedback(published_curves(args.roots, "feedback_rate"), args.out, args.smooth)
    print(markdown(summary_rows, args.threshold))
    if difference_rows:
        print()
        print(markdown_differences(difference_rows))


def draw_feedback(feedback: dict, out: Path, smooth: int) -> None:
    """Annex B's figure of the grid cells (see the module's docstring)."""
    if not feedback:
        return
    path = out.with_name(out.name + "_feedback")
    write_csv(feedback, path.with_suffix(".csv"))
    # the late episodes of a few seeds alone would end the curves in noise
    kept = {}
    for group, points in feedback.items():
        most = points[0][3]  # every seed has a first episode
        kept[group] = [p for p in points if 2 * p[3] >= most]
    smoothed = f"\nmean of {smooth} episodes" if smooth > 1 else ""
    draw_curves(
        kept, f"time steps with feedback (%){smoothed}", "training episode", 1.0, path,
        smooth=smooth, legend="figure",
    )  # fmt: skip


def draw(steps_rows: list[dict], effort_rows: list[dict], out: Path, ylabel: str) -> None:
    tasks = sorted({r["task"] for r in steps_rows})
    # as plot.py: one colour per condition, one line style per method
    conditions = sorted({r["condition"] for r in steps_rows})
    colour = {c: f"C{i % 10}" for i, c in enumerate(conditions)}
    fig, axes = plt.subplots(2, len(tasks), figsize=(5 * len(tasks), 7), squeeze=False)
    for column, task in enumerate(tasks):
        for row, (rows, x, xlabel) in enumerate(
            (
                (steps_rows, "step", "time step"),
                (effort_rows, "effort", "teacher effort (corrections or labels)"),
            )
        ):
            ax = axes[row][column]
            groups = sorted({(r["method"], r["condition"]) for r in rows if r["task"] == task})
            for method, condition in groups:
                pts = [
                    r
                    for r in rows
                    if (r["task"], r["method"], r["condition"]) == (task, method, condition)
                ]
                xs = [p[x] for p in pts]
                seeds = max(p["seeds"] for p in pts)
                (line,) = ax.plot(
                    xs,
                    [100 * p["mean"] for p in pts],
                    linestyle=STYLE.get(method, "--"),  # a dash tuple is no format string
                    color=colour[condition],
                    label=f"{LABEL.get(method, method)} ({condition}; {seeds} seeds)",
                )
                ax.fill_between(
                    xs,
                    [100 * p["low"] for p in pts],
                    [100 * p["high"] for p in pts],
                    color=line.get_color(),
                    alpha=0.15,
                    linewidth=0,
                )
            if x == "effort":
                ax.set_xscale("log")
                # plain numbers at a few round efforts; minor labels would overlap
                ax.set_xticks(
                    [t for t in (300, 1000, 3000, 10000, 30000) if t <= EFFORT_LEVELS[-1]]
                )
                ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                ax.xaxis.set_minor_formatter(NullFormatter())
            finish_panel(ax, task, xlabel, ylabel, legend="none")
    # colours (conditions) and line styles (methods) mean the same in every panel; two
    # entries side by side need two panels' width
    save_with_figure_legend(fig, axes, out, columns=2 if len(tasks) > 1 else 1)


def markdown(rows: list[dict], threshold: float) -> str:
    def ci(r: dict, label: str, fmt: str) -> str:
        m, lo, hi = (r[f"{label}_{k}"] for k in ("mean", "low", "high"))
        return "-" if math.isnan(m) else f"{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"

    lines = [
        f"| task | method | condition | seeds | last step | success there | effort there "
        f"| seeds reaching "
        f"{threshold:g} | step to {threshold:g} | effort to {threshold:g} |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {LABEL.get(r['method'], r['method'])} | {r['condition']} "
            f"| {r['seeds']} | {r['final_step']} | {ci(r, 'final_success', '.2f')} | {ci(r, 'final_effort', '.0f')} "
            f"| {r['seeds_reaching_threshold']} | {ci(r, 'step_to_threshold', '.0f')} "
            f"| {ci(r, 'effort_to_threshold', '.0f')} |"
        )
    return "\n".join(lines)


def markdown_differences(rows: list[dict]) -> str:
    def ci(r: dict, label: str, fmt: str) -> str:
        d, lo, hi = (r[f"{label}_{k}"] for k in ("difference", "low", "high"))
        return f"{d:+{fmt}} [{lo:+{fmt}}, {hi:+{fmt}}]"

    lines = [
        "| task | A minus B | A | B | seeds A / B | evaluations | mean success over them "
        "| effort at the last |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        a, b = (
            f"{LABEL.get(r[f'{x}_method'], r[f'{x}_method'])}, {r[f'{x}_condition']}"
            for x in ("a", "b")
        )
        lines.append(
            f"| {r['task']} | {r['difference']} | {a} | {b} | {r['a_seeds']} / {r['b_seeds']} "
            f"| {r['evaluations']} (to step {r['last_step']}) "
            f"| {ci(r, 'success_all_evals', '.3f')} | {ci(r, 'effort_at_last_step', '.0f')} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
