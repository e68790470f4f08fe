"""How many env-steps the evaluations of the published grid cells add to their trainings.

    python benchmarks/grid_eval_share.py [results/grid]

Reads each published cell's ``*_seeds.csv`` of the thesis' three figures (one row per seed
and evaluation, ``episode_length`` the mean over its episodes) and prints, per method and
over the 36 cells, the evaluation env-steps as a share of the training's env-steps, and the
mean evaluation episode of the plate-slide cells at e = 0.1 from step 5000 on. The grid
projection in the README uses these shares; no timing here, only counting.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
from omegaconf import OmegaConf


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "results/grid")
    rows = []
    for seeds_csv in sorted(root.glob("fig5_[123]/*/*/*_seeds.csv")):
        cfg = OmegaConf.load(seeds_csv.with_name(seeds_csv.name.replace("_seeds.csv", ".yaml")))
        d = pd.read_csv(seeds_csv)
        eval_steps = (d.episode_length * int(cfg.eval_episodes)).sum()
        train_steps = d.seed.nunique() * int(cfg.total_steps)
        late = d[d.step >= 5000].episode_length.mean()
        rows.append(
            (str(seeds_csv.relative_to(root)), cfg.method.name, eval_steps / train_steps, late)
        )
    df = pd.DataFrame(rows, columns=["cell", "method", "eval_share", "late_episode"])
    print(f"{len(df)} cells; evaluation env-steps / training env-steps:")
    print(
        f"  all: mean {df.eval_share.mean():.1%}, range {df.eval_share.min():.1%}-{df.eval_share.max():.1%}"
    )
    for method, g in df.groupby("method"):
        print(f"  {method}: mean {g.eval_share.mean():.1%} over {len(g)} cells")
    plate = df[df.cell.str.startswith("fig5_1/plate-slide/") & df.cell.str.contains("/e0.1_")]
    for _, r in plate.iterrows():
        print(f"  {r.cell}: mean evaluation episode from step 5000 on {r.late_episode:.1f} steps")


if __name__ == "__main__":
    main()
