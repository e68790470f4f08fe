"""Each method's best (e, K) for Figure 5.3, chosen from the published cells of Figures 5.1 and 5.2.

    python recipes/best_setting.py results/grid/fig5_1 results/grid/fig5_2 --out results/grid/fig5_3_best

The rule (``torchrl_coach/runs/best_setting.py``): one (e, K) per method, the one with the
highest mean success over all evaluations, averaged over the seeds and then the three tasks.
Prints, per method, the five candidates best first (each task's mean, the score, the mean
corrections at the end, and the score's difference from the best with a 95 % bootstrap
interval), writes them to ``<out>.csv``, and prints the ``recipes/train.py`` overrides that run
Figure 5.3 with the choice. While cells are missing the choice is marked provisional and the
missing cells are named; ``--complete`` makes that an error instead.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from torchrl_coach.runs.best_setting import (
    CANDIDATES,
    TASKS,
    choose,
    overrides,
    read_cells,
    score_difference,
)
from torchrl_coach.runs.results import resampling_stream

COLUMNS = [
    "method", "error_magnitude", "buffer_size", "rank", *(f"success_{t}" for t in TASKS),
    "score", "corrections", "minus_best", "minus_best_low", "minus_best_high", "missing_tasks",
]  # fmt: skip


def _number(x: float | None, digits: int = 3) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "roots", nargs="+", type=Path, help="published cells (results/grid/fig5_1 ...)"
    )
    parser.add_argument("--out", type=Path, default=Path("results/grid/fig5_3_best"))
    parser.add_argument("--resamples", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap resampling")
    parser.add_argument(
        "--complete", action="store_true", help="refuse to choose while a cell is missing"
    )
    args = parser.parse_args()
    if args.resamples < 1:
        parser.error(f"--resamples must be >= 1, got {args.resamples}.")
    absent = [r for r in args.roots if not r.is_dir()]
    if absent:
        parser.error(f"{absent[0]} is not a folder of published grid cells")
    cells = read_cells(args.roots)
    if not cells:
        parser.error(
            f"no published cell of the thesis' teacher with relative observations under {args.roots}"
        )
    choices = choose(cells)
    rows = []
    for choice in choices:
        # the stream depends on the method alone: adding cells of another does not move it
        g = resampling_stream(args.seed, choice.method)
        for rank, c in enumerate(choice.ranked, 1):
            diff = None if c is choice.best else score_difference(c, choice.best, args.resamples, g)
            rows.append(
                {
                    "method": c.method,
                    "error_magnitude": c.error_magnitude,
                    "buffer_size": c.buffer_size,
                    "rank": rank if not math.isnan(c.score) else "",
                    **{
                        f"success_{t}": _number(sum(v) / len(v)) if (v := c.success.get(t)) else ""
                        for t in TASKS
                    },
                    "score": _number(c.score),
                    "corrections": _number(c.final_corrections, 0),
                    "minus_best": _number(diff[0]) if diff else "",
                    "minus_best_low": _number(diff[1]) if diff else "",
                    "minus_best_high": _number(diff[2]) if diff else "",
                    "missing_tasks": " ".join(c.missing),
                }
            )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)

    print(
        "| method | e | K | "
        + " | ".join(TASKS)
        + " | score | corrections | minus the best [95 %] |"
    )
    print("|" + " --- |" * (len(TASKS) + 6))
    for r in rows:
        diff = (
            f"{r['minus_best']} [{r['minus_best_low']}, {r['minus_best_high']}]"
            if r["minus_best"]
            else ("chosen" if r["rank"] == 1 else "")
        )
        tasks = " | ".join(r[f"success_{t}"] or "missing" for t in TASKS)
        print(
            f"| {r['method']} | {r['error_magnitude']} | {r['buffer_size']} | {tasks} | "
            f"{r['score'] or '-'} | {r['corrections'] or '-'} | {diff} |"
        )
    missing = [
        f"{c.method} e={c.error_magnitude} K={c.buffer_size} on {task}"
        for choice in choices
        for c in choice.ranked
        for task in c.missing
    ]
    print()
    if missing:
        total = len(CANDIDATES) * len(TASKS) * len(choices)
        message = f"{len(missing)} of the {total} cells of Figures 5.1 and 5.2 are missing: " + (
            "; ".join(missing)
        )
        if args.complete:
            print(f"error: {message}", file=sys.stderr)
            raise SystemExit(2)
        print(f"PROVISIONAL choice ({message}).")
    print("python recipes/train.py -m +experiment=fig5_3 " + " ".join(overrides(choices)))


if __name__ == "__main__":
    main()
