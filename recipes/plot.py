"""Plot success rate and feedback rate from run folders, as the thesis' figures do.

    python recipes/plot.py runs/ --out figures/plate_slide
    python recipes/plot.py --wandb multirun/fig5_1/<date> --out figures/fig5_1
    python recipes/plot.py --wandb-runs runs.csv --wandb-chart success.csv --out figures/w

Finds every run under the given folders (a folder with ``logs/scalars``; the
settings are read from the nearest ``config.yaml``), or the W&B runs (``--wandb``:
the offline runs written under a folder; ``--wandb-runs`` and ``--wandb-chart``:
the runs table and charts exported as CSV from the W&B interface, see
docs/tracking.md), groups the runs by task,
method and condition (error magnitude, buffer size, observation, the simulated teacher's
``teacher.oracle_action``) and draws:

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
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from torchrl_coach.runs.cli import report_errors  # noqa: E402
from torchrl_coach.runs.results import (  # noqa: E402
    Run,
    aggregate,
    find_runs,
    oracle_action_of,
    run_config,
    write_csv,
    write_final,
)
from torchrl_coach.runs.tracking import LOG_SUBDIR  # noqa: E402
from torchrl_coach.runs.wandb_runs import find_wandb_runs, read_wandb_csv  # noqa: E402

STYLE = {
    "bd_coach": "-",
    "d_coach": ":",
    "coach": "-.",
    "dagger": "--",
    "hg_dagger": (0, (5, 1, 1, 1)),
}
LABEL = {
    "bd_coach": "BD-COACH", "d_coach": "D-COACH", "coach": "COACH", "dagger": "DAgger",
    "hg_dagger": "HG-DAgger",
}  # fmt: skip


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


def matches(run: Run, selects: list[dict[str, str]]) -> bool:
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
            # runs saved before teacher.oracle_action existed ran the clipped oracle
            value = oracle_action_of(cfg) if key == "teacher.oracle_action" else None
            ok &= _same(value or OmegaConf.select(cfg, path), wanted)
        if ok:
            return True
    return False


def moving_average(values: list[float], window: int) -> list[float]:
    """Trailing mean over up to ``window`` points (the first points average fewer)."""
    out, total = [], 0.0
    for i, v in enumerate(values):
        total += v
        if i >= window:
            total -= values[i - window]
        out.append(total / min(i + 1, window))
    return out


def draw(
    curves,
    ylabel: str,
    xlabel: str,
    scale: float,
    path: Path,
    smooth: int = 1,
    legend: str = "inside",
) -> None:
    """One panel per task, one curve per group with a band of one standard deviation.

    ``legend="figure"``: one legend under the panels, for figures of many groups per panel.
    """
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
            n = points[0][3]  # every seed has a first point (a ragged end has fewer)
            label = f"{LABEL.get(group.method, group.method)} ({group.condition}; {n} seeds)"
            (line,) = ax.plot(
                xs,
                mean,
                linestyle=STYLE.get(group.method, "--"),
                color=colour[group.condition],
                label=label,
            )
            # rates: the band stays within [0, 100] %
            lo = [max(0.0, m - s) for m, s in zip(mean, std)]
            hi = [min(100.0, m + s) for m, s in zip(mean, std)]
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.15, linewidth=0)
        finish_panel(ax, task, xlabel, ylabel, legend="none" if legend == "figure" else legend)
    if legend == "figure":
        save_with_figure_legend(fig, axes, path, columns=2 if len(tasks) > 1 else 1)
    else:
        save_figure(fig, path)


def finish_panel(
    ax,
    task: str,
    xlabel: str,
    ylabel: str,
    legend: str = "inside",
    ylim: tuple[float, float] | None = (-3, 103),
) -> None:
    """Title, axes, grid and legend of one task's panel (percent scale).

    ``legend``: ``"inside"`` the axes; ``"below"`` them, for panels whose curves cross the
    whole plot, where any place inside it hides some point; ``"none"`` where the caller draws
    one legend for the whole figure. ``ylim=None`` leaves the scale to the data (differences,
    whose few points would vanish on the 0-100 scale).
    """
    ax.set_title(task)
    if ylim is not None:
        ax.set_ylim(*ylim)  # percentages: one scale for every panel
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if legend == "below":
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    elif legend == "inside":
        ax.legend(fontsize=7)


def save_with_figure_legend(fig, axes, path: Path, columns: int) -> None:
    """``save_figure`` with one legend for the whole figure, under its panels.

    For figures whose colours and line styles mean the same in every panel: one legend says
    it once, where one per panel repeats it and a legend inside the axes hides some curves.
    An entry is a label; the first panel that draws it gives its handle.
    """
    legend: dict[str, object] = {}
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, handle)
    width, height = fig.get_size_inches()
    below = 0.2 * math.ceil(len(legend) / columns)  # inches: one line per row of entries
    fig.set_size_inches(width, height + below)
    fig.legend(legend.values(), legend.keys(), loc="lower center", ncol=columns, fontsize=8)
    save_figure(fig, path, rect=(0, below / (height + below) + 0.01, 1, 1))


def save_figure(fig, path: Path, rect: tuple[float, float, float, float] | None = None) -> None:
    """``<path>.png`` and ``<path>.pdf``; ``rect``: the part of the figure the panels fill
    (the rest is left to a figure legend)."""
    fig.tight_layout(rect=rect)
    for suffix in (".png", ".pdf"):
        # "tight" grows the saved image to a figure legend wider than the panels (long
        # condition labels) instead of clipping it at the figure's edge.
        fig.savefig(path.with_name(path.name + suffix), dpi=130, bbox_inches="tight")
    plt.close(fig)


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
    parser: argparse.ArgumentParser, found: list[Run], select: list[str], sources: list
) -> list[Run]:
    """The runs of ``found`` matching any ``--select``; a usage error if there are none."""
    try:
        selects = [parse_select(text) for text in select]
    except ValueError as err:
        parser.error(str(err))
    runs = [run for run in found if matches(run, selects)]
    if not runs:
        parser.error(
            f"no runs (run folders with {LOG_SUBDIR}/scalars, W&B runs) under {sources}"
            + (f" matching --select {select}" if selects else "")
        )
    return runs


@report_errors  # no runs found, a bad folder: one "error: ..." line
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="*", type=Path, help="folders holding run folders")
    parser.add_argument(
        "--wandb",
        action="append",
        default=[],
        type=Path,
        metavar="FOLDER",
        help="read the W&B runs written under FOLDER (offline runs, run-*.wandb); repeatable",
    )
    parser.add_argument(
        "--wandb-runs",
        type=Path,
        metavar="CSV",
        help="W&B's runs table exported as CSV (the runs' config columns); with --wandb-chart",
    )
    parser.add_argument(
        "--wandb-chart",
        action="append",
        default=[],
        type=Path,
        metavar="CSV",
        help="a W&B chart's data exported as CSV (eval/success_rate, ...); repeatable",
    )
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
    if not (args.roots or args.wandb or args.wandb_runs):
        parser.error("give run folders, --wandb FOLDER or --wandb-runs CSV --wandb-chart CSV.")
    if bool(args.wandb_runs) != bool(args.wandb_chart):
        parser.error("--wandb-runs (the runs table) and --wandb-chart (its data) go together.")
    found: list[Run] = list(find_runs(args.roots))
    for folder in args.wandb:  # the trainings and sessions; evaluate.py's runs repeat them
        found += [run for run in find_wandb_runs(folder) if run.job_type != "eval"]
    if args.wandb_runs:
        try:
            found += read_wandb_csv(args.wandb_runs, args.wandb_chart)
        except (OSError, ValueError) as err:
            parser.error(str(err))
    runs = selected_runs(parser, found, args.select, [*args.roots, *args.wandb, *args.wandb_chart])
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
    if feedback:  # a W&B chart export may hold the evaluations only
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
    drawn = "_success.png" + (", _feedback.png" if feedback else " (no episode metrics)")
    print(f"{len(runs)} runs in {len(success)} groups -> {args.out}{drawn}")


if __name__ == "__main__":
    main()
