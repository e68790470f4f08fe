"""The robustness study's table and figure: success against the teacher's noise level.

    python recipes/robustness.py results/grid/robustness --out results/robustness

Reads the grid cells that ``configs/experiment/robustness.yaml`` published (each cell's
``<cell>.yaml`` and ``<cell>_seeds.csv``, torchrl_coach/runs/grid.py) under the given folders
(or named by their ``<cell>_seeds.csv``, as ``compare.py --grid`` takes them: e.g. a noiseless
cell of chapter 5's grid as level 0),
groups their seeds by task, method, noise model, level and training length, and writes:

* ``<out>.csv``: per group, the mean over seeds of each seed's mean success over all its
  evaluations, and of its final success, each with its 95 % percentile bootstrap interval
  (``--resamples`` resamples of the seeds), the corrections (interventions for HG-DAgger) at
  the last evaluation, and the share of them the noise made wrong (a dimension whose sign
  differs from the noiseless ``a* - a``, torchrl_coach/teachers/noise.py);
* ``<out>_seeds.csv``: the same per seed;
* ``<out>_differences.csv``: noisy minus noiseless (each level against the same method's
  level 0) and method A minus method B at each level, in each seed's mean success over all
  evaluations and in corrections at the last evaluation, with 95 % bootstrap intervals (each
  group's seeds resampled on their own, from a stream named by the two groups, so that an
  interval does not move as cells are added);
* ``<out>.png/.pdf``: mean success over all evaluations against the level, one panel per
  task and noise model, one line per method, the bootstrap intervals as error bars;
* ``<out>_differences.png/.pdf`` (where some method has its noiseless cell): noisy minus
  noiseless in points of that success, on a scale fitted to the differences, with their
  intervals: the losses that the 0-100 scale of the first figure hides.

A cell with no noise is the level-0 point of every noise model.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from plot import LABEL, STYLE, finish_panel, save_with_figure_legend  # noqa: E402

from torchrl_coach.runs.results import (  # noqa: E402
    bootstrap_difference,
    bootstrap_interval,
    cell_file,
    published_cells,
    resampling_stream,
)

#: The noise models the study sweeps, in the figure's column order, with their axis labels.
MODELS = {
    "sign_flip": "sign-flip probability p",
    "direction_deg": "directional error (degrees)",
    "missed": "missed-correction probability p",
    "delay_steps": "reaction delay (steps)",
    "action_std": "action noise std",
}
COLUMNS = [
    "task", "method", "noise", "level", "total_steps", "seeds",
    "success_all_evals_mean", "success_all_evals_low", "success_all_evals_high",
    "final_success_mean", "final_success_low", "final_success_high",
    "corrections_mean", "wrong_correction_steps_share",
]  # fmt: skip


def cell_noise(cfg) -> list[tuple[str, float]]:
    """``[(model, level)]`` of a cell: its one noise model, or level 0 of every model."""
    noise = {k: float(v) for k, v in ((cfg.get("teacher") or {}).get("noise") or {}).items() if v}
    if len(noise) > 1:
        raise ValueError(f"a cell with several noise models at once ({noise}) is not in the study")
    if noise:
        return list(noise.items())
    return [(model, 0.0) for model in MODELS]


def cell_noise_active(cfg) -> bool:
    return any(v for v in ((cfg.get("teacher") or {}).get("noise") or {}).values())


def read_seeds(folders: list[Path]) -> dict[tuple, dict[int, dict[str, float]]]:
    """``{(task, method, model, level, total_steps): {seed: values}}`` from published cells."""
    groups: dict[tuple, dict[int, dict[str, float]]] = defaultdict(dict)
    # a folder is searched; a cell's own <cell>_seeds.csv names that cell alone (a noiseless
    # cell of another grid as level 0, beside cells of other settings in its folder)
    for table in published_cells(folders):
        settings = cell_file(table, ".yaml")
        cfg = OmegaConf.load(settings)
        per_seed: dict[int, list[dict[str, str]]] = defaultdict(list)
        with table.open(newline="") as f:
            for row in csv.DictReader(f):
                per_seed[int(row["seed"])].append(row)
        for seed, rows in per_seed.items():
            rows.sort(key=lambda r: int(r["step"]))
            success = [float(r["success_rate"]) for r in rows]
            last = rows[-1]
            corrections = float(last["cumulative_corrections"])
            # not logged without noise (none wrong), nor by cells published before the
            # column existed (unknown)
            wrong = last.get("teacher_wrong_correction_steps")
            wrong = (0.0 if not cell_noise_active(cfg) else math.nan) if not wrong else float(wrong)
            values = {
                "all": sum(success) / len(success),
                "final": success[-1],
                "corrections": corrections,
                "wrong_share": wrong / corrections if corrections else math.nan,
                "step": int(last["step"]),
            }
            task, method = str(cfg.env.name).replace("_", "-"), str(cfg.method.name)
            for model, level in cell_noise(cfg):
                key = (task, method, model, level, int(cfg.total_steps))
                if seed in groups[key]:
                    raise ValueError(f"seed {seed} of {key} appears in two cells ({settings})")
                groups[key][seed] = values
    return groups


def summarize(groups, resamples: int, seed: int) -> list[dict]:
    rows = []
    for key in sorted(groups):
        task, method, model, level, total = key
        seeds = groups[key]
        # one resampling stream per group: a group's interval does not move as cells are added
        g = torch.Generator().manual_seed(seed)
        all_m, all_lo, all_hi = bootstrap_interval([v["all"] for v in seeds.values()], resamples, g)
        fin_m, fin_lo, fin_hi = bootstrap_interval(
            [v["final"] for v in seeds.values()], resamples, g
        )
        shares = [v["wrong_share"] for v in seeds.values() if not math.isnan(v["wrong_share"])]
        rows.append(
            {
                "task": task, "method": method, "noise": model, "level": level,
                "total_steps": total, "seeds": len(seeds),
                "success_all_evals_mean": all_m, "success_all_evals_low": all_lo,
                "success_all_evals_high": all_hi,
                "final_success_mean": fin_m, "final_success_low": fin_lo,
                "final_success_high": fin_hi,
                "corrections_mean": sum(v["corrections"] for v in seeds.values()) / len(seeds),
                "wrong_correction_steps_share": sum(shares) / len(shares) if shares else math.nan,
            }
        )  # fmt: skip
    return rows


#: Methods in the order a difference names them ("BD-COACH minus D-COACH", ...).
METHOD_ORDER = ("bd_coach", "d_coach", "coach", "hg_dagger")
DIFFERENCE_COLUMNS = [
    "task", "noise", "level", "total_steps", "difference", "a_method", "a_level", "b_method",
    "b_level", "a_seeds", "b_seeds", "success_all_evals_difference", "success_all_evals_low",
    "success_all_evals_high", "corrections_difference", "corrections_low", "corrections_high",
]  # fmt: skip


def _order(method: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER), method)


def _colours(methods: set[str]) -> dict[str, str]:
    # by a method's place in METHOD_ORDER, not among the methods drawn: one method has one
    # colour in every panel and in every figure, success and differences alike
    return {m: f"C{_order(m)[0] % 10}" for m in methods}


def _noise(key: tuple) -> str:
    """A group's noise model, ``"none"`` at level 0 (every model's noiseless cell)."""
    return key[2] if key[3] > 0 else "none"


def differences(groups, resamples: int, seed: int) -> list[dict]:
    """Noisy minus noiseless for every level of every method, and A minus B for every two
    methods at the same level (``METHOD_ORDER`` says which is A)."""
    pairs = []
    # {(task, noise, level, total_steps): {method: group}}: the noiseless cells, every model's
    # level 0, fall into one entry, so that two methods' noiseless cells are compared once
    by_level: dict[tuple, dict[str, tuple]] = defaultdict(dict)
    for key in sorted(groups):
        task, method, model, level, total = key
        by_level[task, _noise(key), level, total].setdefault(method, key)
        base = (task, method, model, 0.0, total)
        if level > 0 and base in groups:
            pairs.append((f"{model}={level:g} minus none", key, base))
    for methods in by_level.values():
        ordered = sorted(methods, key=_order)
        for i, a in enumerate(ordered):
            pairs.extend((f"{a} minus {b}", methods[a], methods[b]) for b in ordered[i + 1 :])
    rows = []
    for what, a, b in pairs:
        row = {
            "task": a[0], "noise": _noise(a), "level": a[3], "total_steps": a[4],
            "difference": what, "a_method": a[1], "a_level": a[3], "b_method": b[1],
            "b_level": b[3], "a_seeds": len(groups[a]), "b_seeds": len(groups[b]),
        }  # fmt: skip
        g = resampling_stream(seed, f"{_name(a)}|{_name(b)}")
        for label, value in (("success_all_evals", "all"), ("corrections", "corrections")):
            d, lo, hi = bootstrap_difference(
                [v[value] for v in groups[a].values()],
                [v[value] for v in groups[b].values()],
                resamples,
                g,
            )
            row.update({f"{label}_difference": d, f"{label}_low": lo, f"{label}_high": hi})
        rows.append(row)
    return rows


def _name(key: tuple) -> str:
    """A group's name for its resampling stream."""
    task, method, _, level, total = key
    return f"{task}/{method}/{_noise(key)}/{level:g}/{total}"


def _write(path: Path, columns: list[str], rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(
            {k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows
        )


def _draw_panels(
    rows: list[dict],
    out: Path,
    method_key: str,
    colour: dict[str, str],
    series: Callable[[str, list[dict]], tuple[list, list, list, str]],
    ylabel: str,
    ylim: tuple[float, float] | None,
    zero_line: bool = False,
    order: Callable[[str], object] | None = None,
) -> list[dict]:
    """One panel per task and noise model, one errorbar line per method (``rows[method_key]``),
    ``series(method, its rows by level)`` giving ``x, y, [below, above], label``; one legend
    for the figure, methods drawn in ``sorted(..., key=order)``. Returns the series drawn."""
    models = [m for m in MODELS if any(r["noise"] == m and r["level"] > 0 for r in rows)]
    tasks = sorted({r["task"] for r in rows})
    fig, axes = plt.subplots(
        len(tasks), len(models), figsize=(4.2 * len(models), 3.4 * len(tasks)), squeeze=False
    )
    drawn = []
    for i, task in enumerate(tasks):
        for j, model in enumerate(models):
            ax = axes[i][j]
            if zero_line:
                ax.axhline(0.0, color="0.4", lw=0.8)
            mine = [r for r in rows if r["task"] == task and r["noise"] == model]
            for method in sorted({r[method_key] for r in mine}, key=order):
                points = sorted(
                    (r for r in mine if r[method_key] == method), key=lambda r: r["level"]
                )
                x, y, err, label = series(method, points)
                ax.errorbar(
                    x, y, yerr=err, ls=STYLE.get(method, "-"), color=colour[method], marker="o",
                    capsize=3, label=label,
                )  # fmt: skip
                drawn.append(
                    {
                        "task": task, "noise": model, "method": method, "level": x, "points": y,
                        "colour": colour[method],
                    }
                )  # fmt: skip
            steps = sorted({r["total_steps"] for r in mine})
            finish_panel(
                ax,
                f"{task}, {'/'.join(map(str, steps))} steps",
                MODELS[model],
                ylabel,
                legend="none",
                ylim=ylim,
            )
    save_with_figure_legend(fig, axes, out, columns=min(len(colour), 4))
    return drawn


def draw(rows: list[dict], out: Path) -> list[dict]:
    colour = _colours({r["method"] for r in rows})

    def series(method: str, points: list[dict]) -> tuple[list, list, list, str]:
        mean = [r["success_all_evals_mean"] for r in points]
        below = [100 * (m - r["success_all_evals_low"]) for m, r in zip(mean, points)]
        above = [100 * (r["success_all_evals_high"] - m) for m, r in zip(mean, points)]
        low, high = min(r["seeds"] for r in points), max(r["seeds"] for r in points)
        seeds = f"{low}" if low == high else f"{low}-{high}"  # a level-0 cell may have more
        label = f"{LABEL.get(method, method)} ({seeds} seeds)"
        return [r["level"] for r in points], [100 * m for m in mean], [below, above], label

    return _draw_panels(
        rows, out, "method", colour, series, "mean success over all evals (%)", (-3, 103)
    )


def draw_differences(rows: list[dict], out: Path) -> list[dict]:
    """Noisy minus noiseless against the level (the ``"<model>=<level> minus none"`` rows of
    :func:`differences`), in points, one panel per task and noise model, one line per method
    from 0 at level 0. Returns the series drawn; draws nothing where no row is such a pair."""
    rows = [r for r in rows if r["difference"].endswith(" minus none")]
    if not rows:
        return []
    colour = _colours({r["a_method"] for r in rows})

    def series(method: str, points: list[dict]) -> tuple[list, list, list, str]:
        d = [r["success_all_evals_difference"] for r in points]
        below = [0.0] + [100 * (v - r["success_all_evals_low"]) for v, r in zip(d, points)]
        above = [0.0] + [100 * (r["success_all_evals_high"] - v) for v, r in zip(d, points)]
        x = [0.0] + [r["level"] for r in points]
        return x, [0.0] + [100 * v for v in d], [below, above], LABEL.get(method, method)

    return _draw_panels(
        rows, out, "a_method", colour, series, "noisy minus noiseless (points)", None, True, _order
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "folders",
        nargs="+",
        type=Path,
        help="published grid cells: folders (searched) or <cell>_seeds.csv",
    )
    parser.add_argument("--out", type=Path, required=True, help="prefix of the files written")
    parser.add_argument("--resamples", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap resampling")
    args = parser.parse_args()
    groups = read_seeds(args.folders)
    swept = {key[2] for key in groups if key[3] > 0}  # a model's level 0 alone says nothing
    groups = {key: seeds for key, seeds in groups.items() if key[2] in swept}
    if not groups:
        raise SystemExit(f"error: no published robustness cells under {args.folders}")
    rows = summarize(groups, args.resamples, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    _write(args.out.with_name(args.out.name + ".csv"), COLUMNS, rows)
    pairs = differences(groups, args.resamples, args.seed)
    _write(args.out.with_name(args.out.name + "_differences.csv"), DIFFERENCE_COLUMNS, pairs)
    with args.out.with_name(args.out.name + "_seeds.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            [
                "task",
                "method",
                "noise",
                "level",
                "total_steps",
                "seed",
                "success_all_evals",
                "final_success",
                "corrections",
                "wrong_correction_steps_share",
                "last_step",
            ]
        )
        for key in sorted(groups):
            for seed, v in sorted(groups[key].items()):
                writer.writerow(
                    [
                        *key,
                        seed,
                        f"{v['all']:.4f}",
                        v["final"],
                        v["corrections"],
                        f"{v['wrong_share']:.4f}",
                        v["step"],
                    ]
                )
    draw(rows, args.out)
    draw_differences(pairs, args.out.with_name(args.out.name + "_differences"))
    for r in rows:
        print(
            f"{r['task']:>22} {r['method']:>9} {r['noise']:>13}={r['level']:<5g} "
            f"{r['seeds']} seeds: success over all evals {r['success_all_evals_mean']:.3f} "
            f"[{r['success_all_evals_low']:.3f}, {r['success_all_evals_high']:.3f}]"
        )


if __name__ == "__main__":
    main()
