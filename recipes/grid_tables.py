"""Markdown tables of the published grid, as docs/results.md and the README show them.

    python recipes/grid_tables.py results/grid                     # every table
    python recipes/grid_tables.py results/grid --table cells --figure fig5_2

Reads only the published CSVs under ``results/grid``: each cell's ``<cell>_final.csv`` and
``<cell>.csv`` (its curves), ``<figure>/figure_differences.csv`` (``recipes/compare.py --grid``)
and ``fig5_3_best.csv`` (``recipes/best_setting.py``). Tables:

* ``cells``: per figure, one row per task and method, one column per condition: the mean
  success over all evaluations (bold); the success at the last step, mean ± standard
  deviation over seeds; the corrections at the last step, likewise. A cell not published
  reads "not run yet".
* ``differences``: per figure, the differences between cells one factor apart with their 95 %
  bootstrap intervals, as ``compare.py`` wrote them.
* ``choice``: the Figure 5.3 candidates of ``best_setting.py``, best first per method.
* ``summary``: the README's one table of every cell (mean success over all evaluations).

``tests/test_grid_tables.py`` checks that every table here appears as it is in the docs.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Callable
from pathlib import Path

from plot import LABEL

from torchrl_coach.runs.best_setting import METHODS, TASKS

FIGURES = ("fig5_1", "fig5_2", "fig5_3")
TABLES = ("cells", "differences", "choice", "summary")
# Figure 5.2's K = 15000 column is Figure 5.1's e = 0.1 cell, and Figure 5.3's relative
# column is the chosen cell of either: the grid publishes each cell once.
LOOK_IN = {"fig5_1": ("fig5_1",), "fig5_2": ("fig5_2", "fig5_1"), "fig5_3": FIGURES}


def condition(e: float, k: int, observation: str = "relative") -> str:
    """A cell's condition as the grid names it (``e=0.1, K=15000, relative, raw oracle``)."""
    return f"e={e}, K={k}, {observation}, raw oracle"


def _e(text: str) -> str:
    return f"{float(text):g}"


def read_cells(grid: Path) -> dict[tuple[str, str, str, str], dict[str, float]]:
    """``(figure, task, method, condition) -> row`` of every published cell.

    The corrections come from the cell's curve (4 decimals), not from ``_final.csv``,
    which rounds them to one.
    """
    cells = {}
    for final in sorted(grid.glob("fig5_*/*/*/*_final.csv")):
        figure = final.parts[-4]
        curve = final.with_name(final.name.removesuffix("_final.csv") + ".csv")
        with curve.open() as f:
            corrections = [r for r in csv.DictReader(f) if r["curve"] == "cumulative_corrections"]
        last = max(corrections, key=lambda r: int(r["step"]))
        with final.open() as f:
            for r in csv.DictReader(f):
                row = {
                    k: float(r[k])
                    for k in ("all_evals_success_mean", "final_success_mean", "final_success_std")
                }
                row["corrections_mean"] = float(last["mean"])
                row["corrections_std"] = float(last["std"])
                cells[(figure, r["task"], r["method"], r["condition"])] = row
    return cells


def read_choice(grid: Path) -> list[dict[str, str]]:
    with (grid / "fig5_3_best.csv").open() as f:
        return list(csv.DictReader(f))


def best_conditions(choice: list[dict[str, str]]) -> dict[str, tuple[float, int]]:
    """Each method's Figure 5.3 setting: the first-ranked (e, K) of ``fig5_3_best.csv``."""
    return {
        r["method"]: (float(r["error_magnitude"]), int(r["buffer_size"]))
        for r in choice
        if r["rank"] == "1"
    }


def _find(cells: dict, figure: str, task: str, method: str, cond: str) -> dict | None:
    for where in LOOK_IN[figure]:
        if (row := cells.get((where, task, method, cond))) is not None:
            return row
    return None


def _columns(figure: str, best: dict[str, tuple[float, int]]) -> list[tuple[str, Callable]]:
    if figure == "fig5_1":
        return [(f"e = {e:g}", lambda m, e=e: condition(e, 15000)) for e in (0.01, 0.1, 1.0)]
    if figure == "fig5_2":
        return [(f"K = {k}", lambda m, k=k: condition(0.1, k)) for k in (3000, 15000, 30000)]
    return [(o, lambda m, o=o: condition(*best[m], o)) for o in ("relative", "absolute")]


def cells_table(cells: dict, figure: str, best: dict[str, tuple[float, int]]) -> str:
    """Figure ``figure``'s cells: all evals; success at the last step; corrections there."""
    columns = _columns(figure, best)

    def entry(row: dict | None) -> str:
        if row is None:
            return "not run yet"
        return (
            f"**{row['all_evals_success_mean']:.3f}**; "
            f"{row['final_success_mean']:.2f} ± {row['final_success_std']:.2f}; "
            f"{row['corrections_mean']:.0f} ± {row['corrections_std']:.0f}"
        )

    lines = [
        "| task | method | " + " | ".join(h for h, _ in columns) + " |",
        "| --- | --- |" + " --- |" * len(columns),
    ]
    for task in TASKS:
        for method in METHODS:
            values = [entry(_find(cells, figure, task, method, c(method))) for _, c in columns]
            lines.append(f"| {task} | {LABEL[method]} | " + " | ".join(values) + " |")
    return "\n".join(lines)


def _settings(cond: str) -> dict[str, str]:
    e, k, observation, _ = (x.strip() for x in cond.split(","))
    return {"e": _e(e.removeprefix("e=")), "K": k.removeprefix("K="), "observation": observation}


def _difference_label(row: dict[str, str]) -> str:
    if row["difference"].startswith("BD-COACH minus D-COACH"):
        a, b = _settings(row["a_condition"]), _settings(row["b_condition"])
        observation = "" if a["observation"] == "relative" else f", {a['observation']}"
        if (a["e"], a["K"]) == (b["e"], b["K"]):
            return f"BD-COACH minus D-COACH (e = {a['e']}, K = {a['K']}{observation})"
        # Figure 5.3: each method at its own setting (compare.py --methods-at-own-settings)
        return (
            f"BD-COACH (e = {a['e']}, K = {a['K']}) minus D-COACH (e = {b['e']}, K = {b['K']})"
            f"{observation}"
        )
    text = row["difference"].replace("=", " = ")
    for e in ("0.01", "0.1", "1.0"):  # the grid's 1.0 reads 1 in the docs
        text = text.replace(f"e = {e}", f"e = {_e(e)}")
    return f"{LABEL[row['a_method']]}, {text}"


def differences_table(grid: Path, figure: str) -> str:
    """Figure ``figure``'s differences: within a method first, then between the methods."""
    with (grid / figure / "figure_differences.csv").open() as f:
        rows = list(csv.DictReader(f))
    order = {t: i for i, t in enumerate(TASKS)}
    rows.sort(
        key=lambda r: (
            order[r["task"]],
            r["difference"].startswith("BD"),
            r["a_method"],
            r["difference"],
        )
    )
    evaluations = {(r["evaluations"], r["last_step"]) for r in rows}
    if len(evaluations) != 1:
        raise ValueError(
            f"{figure}: cells compared over different evaluations {sorted(evaluations)}"
        )
    count, last_step = evaluations.pop()

    def ci(r: dict[str, str], label: str, digits: int) -> str:
        d, lo, hi = (float(r[f"{label}_{k}"]) for k in ("difference", "low", "high"))
        return f"{d:+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]"

    lines = [
        f"| task | A minus B | mean success over all {count} evaluations "
        f"| corrections at step {last_step} |",
        "| --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {_difference_label(r)} | {ci(r, 'success_all_evals', 3)} "
            f"| {ci(r, 'effort_at_last_step', 0)} |"
        )
    return "\n".join(lines)


def choice_table(choice: list[dict[str, str]]) -> str:
    """The Figure 5.3 candidates, as ``best_setting.py`` ranked them."""
    lines = [
        "| method | e | K | rank | " + " | ".join(TASKS) + " | score | corrections "
        "| minus the first | missing |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in choice:
        minus = ""
        if r["minus_best"]:
            d, lo, hi = (float(r[k]) for k in ("minus_best", "minus_best_low", "minus_best_high"))
            minus = f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}]"
        per_task = [r[f"success_{t}"] or "-" for t in TASKS]
        lines.append(
            f"| {LABEL[r['method']]} | {_e(r['error_magnitude'])} | {r['buffer_size']} "
            f"| {r['rank']} | " + " | ".join(per_task) + f" | {r['score']} | {r['corrections']} "
            f"| {minus} | {r['missing_tasks'].replace(' ', ', ')} |"
        )
    return "\n".join(lines)


def summary_table(cells: dict, best: dict[str, tuple[float, int]]) -> str:
    """Every cell's mean success over all evaluations, its end named where below 1.00."""
    columns = [(f"e = {e:g}", lambda m, e=e: condition(e, 15000)) for e in (0.01, 0.1, 1.0)]
    columns += [(f"K = {k}", lambda m, k=k: condition(0.1, k)) for k in (3000, 30000)]
    columns += [("absolute (at the Figure 5.3 choice)", lambda m: condition(*best[m], "absolute"))]

    def entry(row: dict | None) -> str:
        if row is None:
            return "-"
        text = f"{row['all_evals_success_mean']:.3f}"
        end = row["final_success_mean"]
        return text if end >= 0.995 else f"{text} (ends at {end:.2f})"

    lines = [
        "| task | method | " + " | ".join(h for h, _ in columns) + " |",
        "| --- | --- |" + " --- |" * len(columns),
    ]
    for task in TASKS:
        for method in METHODS:
            values = [entry(_find(cells, "fig5_3", task, method, c(method))) for _, c in columns]
            lines.append(f"| {task} | {LABEL[method]} | " + " | ".join(values) + " |")
    return "\n".join(lines)


def tables(grid: Path, table: str | None = None, figure: str | None = None) -> dict[str, str]:
    """``name -> markdown`` of the tables asked for (all of them by default)."""
    cells, choice = read_cells(grid), read_choice(grid)
    best = best_conditions(choice)
    out = {}
    for fig in [figure] if figure else FIGURES:
        if table in (None, "cells"):
            out[f"cells {fig}"] = cells_table(cells, fig, best)
        if table in (None, "differences") and (grid / fig / "figure_differences.csv").exists():
            out[f"differences {fig}"] = differences_table(grid, fig)
    if table in (None, "choice"):
        out["choice"] = choice_table(choice)
    if table in (None, "summary"):
        out["summary"] = summary_table(cells, best)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("grid", type=Path, help="the published grid (results/grid)")
    parser.add_argument("--table", choices=TABLES, help="one kind of table (default: all)")
    parser.add_argument("--figure", choices=FIGURES, help="one figure's tables (default: all)")
    args = parser.parse_args()
    missing = [
        p for p in (args.grid, args.grid / "fig5_3_best.csv") if not p.exists()
    ]  # checked here so that a wrong path reads as one line, not a traceback
    if missing:
        parser.error(f"{missing[0]} not found: give the published grid folder (results/grid)")
    for name, text in tables(args.grid, args.table, args.figure).items():
        print(f"<!-- {name} -->\n{text}\n")


if __name__ == "__main__":
    sys.exit(main())
