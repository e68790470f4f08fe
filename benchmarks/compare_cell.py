"""A many-seeds run folder against a published grid cell: where the seeds part and what they end at.

    python recipes/train.py method=d_coach num_seeds=20 buffer_size=15000 error_magnitude=0.1 \
        hydra.run.dir=/tmp/cell
    python benchmarks/compare_cell.py /tmp/cell \
        results/grid/fig5_1/plate-slide/d_coach/e0.1_K15000_relative_raw_seed0_n20_seeds.csv

Reads the run folder's evaluations as the grid reads them
(``torchrl_coach.runs.results.evaluations``) and the cell's
``*_seeds.csv`` (one row per seed and evaluation), and prints, per key, how many of the
(seed, evaluation) rows are equal, the first evaluation at which each seed's corrections
differ, and the mean and standard deviation over the seeds at a few evaluations and at the
end. The same command on another CPU need not give the same bits (float results differ in
the last bits between processors, and a closed loop of teacher and policy amplifies them
once a decision of the teacher falls within rounding of its threshold), so the seeds can
part early and still agree in distribution.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from torchrl_coach.runs.results import evaluations, find_runs

KEYS = ("success_rate", "cumulative_corrections", "episode_length")


def read_run(folder: Path) -> pd.DataFrame:
    """The seeds' evaluations of a many-seeds run folder, a row per seed and evaluation."""
    rows = evaluations(find_runs([folder]))
    if not rows:
        raise SystemExit(f"{folder} holds no evaluation logs of a run.")
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a many-seeds run folder")
    parser.add_argument("cell", type=Path, help="a published cell's *_seeds.csv")
    args = parser.parse_args()
    run, cell = read_run(args.run), pd.read_csv(args.cell)
    both = run.merge(cell, on=["seed", "step"], suffixes=("_run", "_cell"))
    print(f"{len(run)} rows in the run, {len(cell)} in the cell, {len(both)} in both")
    for key in KEYS:
        equal = int((both[f"{key}_run"] == both[f"{key}_cell"]).sum())
        print(f"  {key:24s} equal in {equal} / {len(both)} rows")
    parted = both[both.cumulative_corrections_run != both.cumulative_corrections_cell]
    first = parted.groupby("seed").step.min()
    print(f"first evaluation with other corrections, per seed: {first.to_dict()}")
    steps = sorted(both.step.unique())
    shown = [s for i, s in enumerate(steps) if i in (0, 1, 3, 9, len(steps) - 1)]
    print("\nmean (std) over the seeds:")
    print(f"  {'step':>6s}  {'success run':>12s}  {'success cell':>12s}  corrections run    cell")
    for step in shown:
        at = both[both.step == step]
        print(
            f"  {step:6d}  {at.success_rate_run.mean():12.2f}  {at.success_rate_cell.mean():12.2f}  "
            f"{at.cumulative_corrections_run.mean():8.0f} ({at.cumulative_corrections_run.std():3.0f})"
            f"  {at.cumulative_corrections_cell.mean():8.0f} ({at.cumulative_corrections_cell.std():3.0f})"
        )


if __name__ == "__main__":
    main()
