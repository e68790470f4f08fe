"""Plot success rate and feedback rate from run folders, as the thesis' figures do.

    python recipes/plot.py runs/ --out figures/plate_slide

Finds every run under the given folders (a folder with ``logs/scalars``; the
settings are read from the nearest ``config.yaml``), groups the runs by task,
method and condition (error magnitude, buffer size, observation) and draws:

* ``<out>_success.png/.pdf``: success rate against time step, the mean across
  seeds with a band of one standard deviation, one panel per task, BD-COACH
  solid and D-COACH dotted (Figures 5.1-5.3);
* ``<out>_feedback.png/.pdf``: percent of time steps with feedback per
  episode, against the episode (Annex B);
* ``<out>_success.csv``, ``<out>_corrections.csv``: the aggregated numbers the
  success figure is drawn from, and the cumulative corrections at each evaluation.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from torchrl_coach.tracking import LOG_SUBDIR, read_scalars  # noqa: E402

STYLE = {"bd_coach": "-", "d_coach": ":"}
LABEL = {"bd_coach": "BD-COACH", "d_coach": "D-COACH"}


@dataclass(frozen=True)
class Group:
    task: str
    method: str
    condition: str


def find_runs(roots: list[Path]) -> list[Path]:
    runs = set()
    for root in roots:
        for scalars in root.rglob(f"{LOG_SUBDIR}/scalars"):
            runs.add(scalars.parent.parent)
    return sorted(runs)


def run_config(run: Path):
    for folder in (run, *run.parents):
        if (folder / "config.yaml").is_file():
            return OmegaConf.load(folder / "config.yaml")
    raise FileNotFoundError(f"no config.yaml at or above {run}")


def group_of(run: Path) -> Group:
    cfg = run_config(run)
    condition = f"e={cfg.error_magnitude}, K={cfg.buffer_size}"
    if not str(cfg.env.name).startswith("kuka"):
        condition += f", {cfg.observation}"
    return Group(str(cfg.env.name), str(cfg.method.name), condition)


def mean_std(values: list[float]) -> tuple[float, float]:
    m = sum(values) / len(values)
    var = sum((v - m) ** 2 for v in values) / len(values)
    return m, math.sqrt(var)


def aggregate(runs: list[Path], prefix: str, metric: str, x: str | None = None):
    """``{group: [(x, mean, std, n), ...]}`` over the runs of each group."""
    per_group: dict[Group, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    for run in runs:
        table = read_scalars(run, prefix=prefix)
        group = group_of(run)
        for step, row in table.items():
            if metric in row:
                key = row[x] if x else step
                per_group[group][key].append(row[metric])
    return {
        g: [(k, *mean_std(v), len(v)) for k, v in sorted(points.items())]
        for g, points in per_group.items()
    }


def draw(curves, ylabel: str, xlabel: str, scale: float, path: Path) -> None:
    tasks = sorted({g.task for g in curves})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for group in sorted((g for g in curves if g.task == task), key=lambda g: g.method):
            points = curves[group]
            xs = [p[0] for p in points]
            mean = [scale * p[1] for p in points]
            std = [scale * p[2] for p in points]
            n = max(p[3] for p in points)
            label = f"{LABEL.get(group.method, group.method)} ({group.condition}; {n} seeds)"
            (line,) = ax.plot(xs, mean, STYLE.get(group.method, "--"), label=label)
            # rates: the band stays within [0, 100] %
            lo = [max(0.0, m - s) for m, s in zip(mean, std)]
            hi = [min(100.0, m + s) for m, s in zip(mean, std)]
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.15, linewidth=0)
        ax.set_title(task)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    for suffix in (".png", ".pdf"):
        fig.savefig(path.with_name(path.name + suffix), dpi=130)
    plt.close(fig)


def write_csv(curves, path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "method", "condition", "step", "mean", "std", "seeds"])
        for g, points in sorted(curves.items(), key=lambda kv: (kv[0].task, kv[0].method)):
            for step, m, s, n in points:
                writer.writerow(
                    [g.task, g.method, g.condition, int(step), f"{m:.4f}", f"{s:.4f}", n]
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="+", type=Path, help="folders holding run folders")
    parser.add_argument("--out", type=Path, default=Path("figures/results"))
    args = parser.parse_args()
    runs = find_runs(args.roots)
    if not runs:
        parser.error(f"no run folders (with {LOG_SUBDIR}/scalars) under {args.roots}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    success = aggregate(runs, "eval/", "success_rate")
    draw(
        success,
        "success rate (%)",
        "time step",
        100.0,
        args.out.with_name(args.out.name + "_success"),
    )
    write_csv(success, args.out.with_name(args.out.name + "_success.csv"))
    corrections = aggregate(runs, "eval/", "cumulative_corrections")
    write_csv(corrections, args.out.with_name(args.out.name + "_corrections.csv"))
    feedback = aggregate(runs, "episode/", "feedback_rate", x="index")
    draw(
        feedback,
        "time steps with feedback (%)",
        "episode",
        1.0,
        args.out.with_name(args.out.name + "_feedback"),
    )
    print(f"{len(runs)} runs in {len(success)} groups -> {args.out}_success.png, _feedback.png")


if __name__ == "__main__":
    main()
