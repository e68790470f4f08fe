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
  success figure is drawn from, and the cumulative corrections at each evaluation;
* ``<out>_final.csv``: one row per group: the success rate at the last
  evaluation, averaged over the last five and over all evaluations (how fast
  it learned), and the corrections at the end (mean and standard deviation
  across seeds), also printed as a Markdown table.

Curves of one condition share a colour across methods, so a panel reads as
pairs (solid BD-COACH, dotted D-COACH) per condition.
"""

from __future__ import annotations

import argparse
import csv
import functools
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from torchrl_coach.tracking import LOG_SUBDIR, read_scalars  # noqa: E402

# One read per run and prefix: the success table, the corrections table and the final
# table all read a run's "eval/" scalars (the returned tables are only read, never changed).
scalars = functools.cache(read_scalars)

STYLE = {"bd_coach": "-", "d_coach": ":", "coach": "-.", "dagger": "--"}
LABEL = {"bd_coach": "BD-COACH", "d_coach": "D-COACH", "coach": "COACH", "dagger": "DAgger"}


@dataclass(frozen=True, order=True)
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


@functools.cache  # each figure reads a run's config several times
def run_config(run: Path):
    for folder in (run, *run.parents):
        if (folder / "config.yaml").is_file():
            return OmegaConf.load(folder / "config.yaml")
    raise FileNotFoundError(f"no config.yaml at or above {run}")


def parse_select(text: str) -> dict[str, str]:
    """``"method=bd_coach,error_magnitude=0.1"`` -> ``{"method": "bd_coach", ...}``."""
    out = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--select takes key=value[,key=value...], got {text!r}.")
        out[key.strip()] = value.strip()
    return out


def _same(value, wanted: str) -> bool:
    try:  # numbers compare as numbers: 0.1 == 0.10, 15000 == 15000.0
        return float(value) == float(wanted)
    except (TypeError, ValueError):
        return str(value) == wanted


def matches(run: Path, selects: list[dict[str, str]]) -> bool:
    """Whether the run's config matches any of ``selects`` (all keys of one); no selects: yes.

    ``method`` and ``env`` compare with ``method.name`` and ``env.name``.
    """
    if not selects:
        return True
    cfg = run_config(run)
    for select in selects:
        ok = True
        for key, wanted in select.items():
            path = f"{key}.name" if key in ("method", "env") else key
            ok &= _same(OmegaConf.select(cfg, path), wanted)
        if ok:
            return True
    return False


def group_of(run: Path) -> Group:
    cfg = run_config(run)
    condition = f"e={cfg.error_magnitude}, K={cfg.buffer_size}"
    if cfg.method.name == "coach":  # no buffer
        condition = f"e={cfg.error_magnitude}"
    elif cfg.method.name == "dagger":  # neither e nor K
        d = cfg.dagger
        condition = f"T={d.steps_per_iteration}, p={d.beta} {d.beta_schedule}"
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
        table = scalars(run, prefix=prefix)
        group = group_of(run)
        for step, row in table.items():
            if metric in row:
                key = row[x] if x else step
                per_group[group][key].append(row[metric])
    return {
        g: [(k, *mean_std(v), len(v)) for k, v in sorted(points.items())]
        for g, points in per_group.items()
    }


def moving_average(values: list[float], window: int) -> list[float]:
    """Trailing mean over up to ``window`` points (the first points average fewer)."""
    out, total = [], 0.0
    for i, v in enumerate(values):
        total += v
        if i >= window:
            total -= values[i - window]
        out.append(total / min(i + 1, window))
    return out


def draw(curves, ylabel: str, xlabel: str, scale: float, path: Path, smooth: int = 1) -> None:
    tasks = sorted({g.task for g in curves})
    conditions = sorted({g.condition for g in curves})
    colour = {c: f"C{i % 10}" for i, c in enumerate(conditions)}
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        in_task = (g for g in curves if g.task == task)
        for group in sorted(in_task, key=lambda g: (g.condition, g.method)):
            points = curves[group]
            xs = [p[0] for p in points]
            mean = moving_average([scale * p[1] for p in points], smooth)
            std = moving_average([scale * p[2] for p in points], smooth)
            n = max(p[3] for p in points)
            label = f"{LABEL.get(group.method, group.method)} ({group.condition}; {n} seeds)"
            (line,) = ax.plot(
                xs, mean, STYLE.get(group.method, "--"), color=colour[group.condition], label=label
            )
            # rates: the band stays within [0, 100] %
            lo = [max(0.0, m - s) for m, s in zip(mean, std)]
            hi = [min(100.0, m + s) for m, s in zip(mean, std)]
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.15, linewidth=0)
        ax.set_title(task)
        ax.set_ylim(-3, 103)  # both figures plot percentages: one scale for every panel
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


def per_seed_final(runs: list[Path], last: int = 5) -> dict[Group, list[dict[str, float]]]:
    """Per group, one entry per seed: its last evaluation and its mean over the last ``last``."""
    out: dict[Group, list[dict[str, float]]] = defaultdict(list)
    for run in runs:
        table = scalars(run, prefix="eval/")
        steps = sorted(s for s, row in table.items() if "success_rate" in row)
        if not steps:
            continue
        curve = [table[s]["success_rate"] for s in steps]
        tail = curve[-last:]
        corrections = [table[s].get("cumulative_corrections") for s in steps]
        out[group_of(run)].append(
            {
                "step": steps[-1],
                "final": table[steps[-1]]["success_rate"],
                "last": sum(tail) / len(tail),
                "all": sum(curve) / len(curve),
                "corrections": corrections[-1] if corrections[-1] is not None else math.nan,
            }
        )
    return out


FINAL_COLUMNS = [
    "task", "method", "condition", "seeds", "final_step",
    "final_success_mean", "final_success_std", "last5_success_mean", "last5_success_std",
    "all_evals_success_mean", "corrections_mean", "corrections_std",
]  # fmt: skip


def write_final(runs: list[Path], path: Path) -> list[dict[str, str]]:
    """``<out>_final.csv``; returns its rows."""
    rows = []
    for g, seeds in sorted(per_seed_final(runs).items()):
        final_m, final_s = mean_std([s["final"] for s in seeds])
        last_m, last_s = mean_std([s["last"] for s in seeds])
        all_m, _ = mean_std([s["all"] for s in seeds])
        corr_m, corr_s = mean_std([s["corrections"] for s in seeds])
        rows.append(
            {
                "task": g.task,
                "method": g.method,
                "condition": g.condition,
                "seeds": str(len(seeds)),
                "final_step": str(int(min(s["step"] for s in seeds))),
                "final_success_mean": f"{final_m:.4f}",
                "final_success_std": f"{final_s:.4f}",
                "last5_success_mean": f"{last_m:.4f}",
                "last5_success_std": f"{last_s:.4f}",
                "all_evals_success_mean": f"{all_m:.4f}",
                "corrections_mean": f"{corr_m:.1f}",
                "corrections_std": f"{corr_s:.1f}",
            }
        )
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FINAL_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return rows


def markdown_table(rows: list[dict[str, str]]) -> str:
    lines = [
        "| task | method | condition | seeds | step | final success | last 5 evals "
        "| all evals | corrections |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {LABEL.get(r['method'], r['method'])} | {r['condition']} "
            f"| {r['seeds']} | {r['final_step']} "
            f"| {float(r['final_success_mean']):.2f} ± {float(r['final_success_std']):.2f} "
            f"| {float(r['last5_success_mean']):.2f} ± {float(r['last5_success_std']):.2f} "
            f"| {float(r['all_evals_success_mean']):.2f} "
            f"| {float(r['corrections_mean']):.0f} ± {float(r['corrections_std']):.0f} |"
        )
    return "\n".join(lines)


def selected_runs(
    parser: argparse.ArgumentParser, roots: list[Path], select: list[str]
) -> list[Path]:
    """The runs under ``roots`` matching any ``--select``; a usage error if there are none."""
    try:
        selects = [parse_select(text) for text in select]
    except ValueError as err:
        parser.error(str(err))
    runs = [run for run in find_runs(roots) if matches(run, selects)]
    if not runs:
        parser.error(
            f"no run folders (with {LOG_SUBDIR}/scalars) under {roots}"
            + (f" matching --select {select}" if selects else "")
        )
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="+", type=Path, help="folders holding run folders")
    parser.add_argument("--out", type=Path, default=Path("figures/results"))
    parser.add_argument(
        "--select",
        action="append",
        default=[],
        metavar="KEY=VALUE[,KEY=VALUE...]",
        help="keep the runs whose config matches all pairs of one --select (repeatable: any); "
        "e.g. --select error_magnitude=0.1,buffer_size=15000 --select method=d_coach",
    )
    parser.add_argument(
        "--smooth",
        type=int,
        default=10,
        help="feedback figure: trailing mean over this many episodes (1: none); CSVs stay raw",
    )
    args = parser.parse_args()
    if args.smooth < 1:
        parser.error(f"--smooth must be >= 1 episode, got {args.smooth}.")
    runs = selected_runs(parser, args.roots, args.select)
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
    smoothed = f" (mean of {args.smooth} episodes)" if args.smooth > 1 else ""
    draw(
        feedback,
        "time steps with feedback (%)" + smoothed,
        "episode",
        1.0,
        args.out.with_name(args.out.name + "_feedback"),
        smooth=args.smooth,
    )
    rows = write_final(runs, args.out.with_name(args.out.name + "_final.csv"))
    print(markdown_table(rows))
    print(f"{len(runs)} runs in {len(success)} groups -> {args.out}_success.png, _feedback.png")


if __name__ == "__main__":
    main()
