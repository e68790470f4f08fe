"""Tables of results from run folders: the numbers behind the figures and ``results/``.

``recipes/plot.py`` draws the figures from these tables; :mod:`torchrl_coach.runs.grid` writes a
grid cell's tables into ``results/`` as the cell finishes. A run is a folder with
``logs/scalars`` (a single run, or a seed of a many-seed run); its settings are read from the
nearest ``config.yaml`` at or above it.
"""

from __future__ import annotations

import bisect
import csv
import functools
import math
import zlib
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_coach.runs.tracking import LOG_SUBDIR, read_scalars
from torchrl_coach.runs.wandb_runs import WandbRun
from torchrl_coach.settings import teacher_as_saved
from torchrl_coach.teachers.simulated import DEFAULT_EPSILON, THESIS_ALPHA, THESIS_TAU

#: b, a batch update every b steps: Table 4.1 of the thesis.
THESIS_BUFFER_SAMPLING_RATE = 10

#: A run folder, or a run read from W&B (an offline run file or a CSV export)
Run = Path | WandbRun


# One read per run and prefix: the success table, the corrections table and the final
# table all read a run's "eval/" scalars (the returned tables are only read, never changed).
@functools.cache
def scalars(run: Run, prefix: str = "") -> dict[int, dict[str, float]]:
    if isinstance(run, WandbRun):
        return run.scalars(prefix)
    return read_scalars(run, prefix=prefix)


def oracle_action_of(cfg: DictConfig) -> str | None:
    """The run's ``teacher.oracle_action`` (None without a simulated teacher).

    Runs saved before the setting existed compared the clipped oracle.
    """
    teacher = teacher_as_saved(cfg.get("teacher"))
    return str(teacher["oracle_action"]) if teacher.get("kind") == "simulated" else None


def noise_of(cfg: DictConfig) -> str:
    """The run's non-zero ``teacher.noise.*`` levels, e.g. ``"sign_flip=0.1"`` ("" for none)."""
    noise = (cfg.get("teacher") or {}).get("noise") or {}
    return " ".join(f"{k}={v}" for k, v in noise.items() if v)


@dataclass(frozen=True, order=True)
class Group:
    task: str
    method: str
    condition: str


def find_runs(roots: list[Path]) -> list[Path]:
    """The run folders (``logs/scalars`` in them) under ``roots``.

    A many-seeds folder's own logs hold only the aggregate across its seeds: the runs
    are its ``seed_<s>/`` folders.
    """
    runs = set()
    for root in roots:
        for scalars in root.rglob(f"{LOG_SUBDIR}/scalars"):
            folder = scalars.parent.parent
            if not _holds_many_seeds(folder):
                runs.add(folder)
    return sorted(runs)


def _holds_many_seeds(folder: Path) -> bool:
    # Its own config (a seed's folder has none) trains num_seeds > 1.
    path = folder / "config.yaml"
    return path.is_file() and int(OmegaConf.load(path).get("num_seeds", 1)) > 1


def seed_of(run: Path) -> int:
    """A run's seed: ``seed_<s>/`` of a many-seeds folder, else its config's ``seed``."""
    prefix, _, index = run.name.partition("_")
    return int(index) if prefix == "seed" else int(run_config(run).seed)


def evaluations(runs: list[Path]) -> list[dict[str, float]]:
    """One table of the runs' evaluations, a row per run and evaluation step.

    Rows hold ``seed``, ``step`` and the ``eval/`` metrics (without the prefix), read
    afresh from the runs' logs (a training may still be writing them);
    ``evaluations(find_runs([folder]))`` is a many-seeds folder's table of its seeds,
    in step order.
    """
    rows = [
        {**row, "seed": seed_of(run), "step": step}
        for run in runs
        for step, row in read_scalars(run, prefix="eval/").items()
    ]
    return sorted(rows, key=lambda row: (row["step"], row["seed"]))


@functools.cache  # each figure reads a run's config several times
def run_config(run: Run) -> DictConfig:
    if isinstance(run, WandbRun):
        return run.nested_config()
    for folder in (run, *run.parents):
        if (folder / "config.yaml").is_file():
            return OmegaConf.load(folder / "config.yaml")
    raise FileNotFoundError(f"no config.yaml at or above {run}")


def group_of(run: Run) -> Group:
    cfg = run_config(run)
    parts = [f"e={cfg.error_magnitude}", f"K={cfg.buffer_size}"]
    if cfg.method.name == "coach":  # no buffer
        parts = [f"e={cfg.error_magnitude}"]
    elif cfg.method.name == "dagger":  # neither e nor K
        d = cfg.dagger
        parts = [f"T={d.steps_per_iteration}", f"p={d.beta} {d.beta_schedule}"]
        if int(d.get("epochs", 1)) != 1:  # passes over the aggregate per iteration
            parts.append(f"{d.epochs} epochs")
    elif cfg.method.name == "hg_dagger":  # neither: its data set keeps every intervention
        parts = []
    if cfg.method.name == "bd_coach" and cfg.get("human_model_feedback") == "rounded":
        parts.append("rounded H")  # the ablation of BD-COACH's batch labels
    b = int(cfg.get("buffer_sampling_rate", THESIS_BUFFER_SAMPLING_RATE))
    if cfg.method.name in ("d_coach", "bd_coach", "hg_dagger") and b != THESIS_BUFFER_SAMPLING_RATE:
        parts.append(f"b {b}")  # named only where it is not the thesis' (as epsilon below)
    if not str(cfg.env.name).startswith("kuka"):
        parts.append(str(cfg.observation))
    oracle_action = oracle_action_of(cfg)
    teacher = cfg.get("teacher") or {}
    if oracle_action is not None:  # runs of different teachers never share a curve
        parts.append(f"{oracle_action} oracle")
        rate = (teacher.get("alpha", THESIS_ALPHA), teacher.get("tau", THESIS_TAU))
        if rate != (THESIS_ALPHA, THESIS_TAU):
            parts.append(f"alpha {teacher.alpha} tau {teacher.tau}")  # not the thesis' P_h
        if float(teacher.get("epsilon", DEFAULT_EPSILON)) != DEFAULT_EPSILON:
            parts.append(f"epsilon {teacher.epsilon}")
    elif teacher.get("kind") == "person":
        # its rate of noticing (P_h) sets how many corrections a training gets
        parts.append(f"person-like teacher, alpha {teacher.alpha}")
    strategy = cfg.env.get("strategy")
    if strategy not in (None, "reactive"):  # another scripted strategy is another teacher
        parts.append(f"{strategy} strategy")
    if not (cfg.env.get("env_kwargs") or {}).get("observation_velocity", True):
        parts.append("no velocities")
    noise = noise_of(cfg)
    if noise:  # nor do runs of a noisy and a perfect teacher
        parts.append(f"noise {noise}")
    condition = ", ".join(parts)
    return Group(str(cfg.env.name), str(cfg.method.name), condition)


def resampling_stream(seed: int, key: str) -> torch.Generator:
    """The bootstrap's random stream for the sample(s) named ``key``, from ``seed`` and that
    name alone: an interval stays the same when other samples are added to a table."""
    return torch.Generator().manual_seed(zlib.crc32(f"{seed}|{key}".encode()))


def bootstrap_interval(
    values: list[float], resamples: int, generator: torch.Generator
) -> tuple[float, float, float]:
    """``(mean, low, high)``: the mean and its 95 % percentile bootstrap interval."""
    x = torch.tensor(values, dtype=torch.float64)
    if x.numel() == 1:
        return float(x[0]), float(x[0]), float(x[0])
    index = torch.randint(0, x.numel(), (resamples, x.numel()), generator=generator)
    means = x[index].mean(-1)
    low, high = torch.quantile(means, torch.tensor([0.025, 0.975], dtype=torch.float64))
    return float(x.mean()), float(low), float(high)


def bootstrap_difference(
    a: list[float], b: list[float], resamples: int, generator: torch.Generator
) -> tuple[float, float, float]:
    """``(mean(a) - mean(b), low, high)``: the difference and its 95 % percentile bootstrap interval.

    ``a`` and ``b`` are two independent samples (the seeds of two runs), so each is resampled
    on its own: the interval is that of the difference of the two resampled means.
    """
    x, y = (torch.tensor(v, dtype=torch.float64) for v in (a, b))
    if x.numel() == 0 or y.numel() == 0:
        raise ValueError(f"both samples need values, got {x.numel()} and {y.numel()}")
    # a before b, from the one generator: the same seed gives the same interval
    means = [
        v[torch.randint(0, v.numel(), (resamples, v.numel()), generator=generator)].mean(-1)
        for v in (x, y)
    ]
    low, high = torch.quantile(
        means[0] - means[1], torch.tensor([0.025, 0.975], dtype=torch.float64)
    )
    return float(x.mean() - y.mean()), float(low), float(high)


def mean_std(values: list[float]) -> tuple[float, float]:
    m = sum(values) / len(values)
    var = sum((v - m) ** 2 for v in values) / len(values)
    return m, math.sqrt(var)


def aggregate(runs: list[Run], prefix: str, metric: str, x: str | None = None):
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


CURVE_COLUMNS = ["task", "method", "condition", "step", "mean", "std", "seeds"]


def curve_rows(curves) -> list[list]:
    """:func:`aggregate`'s curves as rows of :data:`CURVE_COLUMNS`, by task and method."""
    rows = []
    for g, points in sorted(curves.items(), key=lambda kv: (kv[0].task, kv[0].method)):
        for step, m, s, n in points:
            rows.append([g.task, g.method, g.condition, int(step), f"{m:.4f}", f"{s:.4f}", n])
    return rows


def write_csv(curves, path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CURVE_COLUMNS)
        writer.writerows(curve_rows(curves))


def per_seed_final(runs: list[Run], last: int = 5) -> dict[Group, list[dict[str, float]]]:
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


def write_final(runs: list[Run], path: Path) -> list[dict[str, str]]:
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


#: One seed's learning curve: ``(step, cumulative corrections, success rate)`` per evaluation.
SeedCurve = list[tuple[int, float, float]]


def published_cells(roots: list[Path]) -> Iterator[Path]:
    """Each grid cell's ``<cell>_seeds.csv`` under ``roots`` (a root may be one such file)."""
    for root in roots:
        if root.is_file() and not root.name.endswith("_seeds.csv"):
            raise ValueError(f"{root} is not a grid cell's <cell>_seeds.csv nor a folder")
        yield from [root] if root.is_file() else sorted(root.rglob("*_seeds.csv"))


def cell_file(seeds_csv: Path, suffix: str) -> Path:
    """The cell's file with ``suffix`` beside its ``<cell>_seeds.csv``."""
    return seeds_csv.with_name(seeds_csv.name[: -len("_seeds.csv")] + suffix)


def published_seed_curves(roots: list[Path]) -> dict[Group, list[SeedCurve]]:
    """Per group, per seed, the curves of the grid cells published under ``roots``.

    Reads each ``<cell>_seeds.csv`` that :mod:`torchrl_coach.runs.grid` writes beside the
    cell's ``<cell>_final.csv`` (which names its task, method and condition), so the figures
    and intervals of a grid can be made again from ``results/`` alone, without the run folders.
    A root may also be one cell's ``<cell>_seeds.csv`` (a few cells of a larger grid).
    Cells of one group (the same task, method and condition: one cell per seed, as DAgger's
    are) make one group of all their seeds.
    """
    out: dict[Group, list[SeedCurve]] = defaultdict(list)
    for seeds_csv in published_cells(roots):
        final_csv = cell_file(seeds_csv, "_final.csv")
        with final_csv.open(newline="") as f:
            final = next(csv.DictReader(f))
        group = Group(final["task"], final["method"], final["condition"])
        per_seed: dict[int, SeedCurve] = defaultdict(list)
        with seeds_csv.open(newline="") as f:
            for row in csv.DictReader(f):
                per_seed[int(row["seed"])].append(
                    (
                        int(row["step"]),
                        float(row["cumulative_corrections"]),
                        float(row["success_rate"]),
                    )
                )
        out[group] += [sorted(per_seed[s]) for s in sorted(per_seed)]
    return out


def published_curves(roots: list[Path], curve: str) -> dict[Group, list[tuple]]:
    """Per group, one curve of the grid cells published under ``roots``, as :func:`aggregate`
    gives it: ``[(x, mean, std, seeds), ...]`` from each cell's ``<cell>.csv``.

    ``curve`` names the rows to read (``feedback_rate``: per training episode, Annex B). Roots
    are read as :func:`published_seed_curves` reads them. Cells of one group (one cell per seed)
    are pooled: the mean weighted by seeds, the standard deviation of all their seeds together.
    """
    sums: dict[Group, dict[int, list[float]]] = defaultdict(lambda: defaultdict(lambda: [0.0] * 3))
    for seeds_csv in published_cells(roots):
        with cell_file(seeds_csv, ".csv").open(newline="") as f:
            for row in csv.DictReader(f):
                if row["curve"] != curve:
                    continue
                group = Group(row["task"], row["method"], row["condition"])
                n, m, sd = int(row["seeds"]), float(row["mean"]), float(row["std"])
                acc = sums[group][int(row["step"])]
                acc[0] += n
                acc[1] += n * m
                acc[2] += n * (sd * sd + m * m)  # the population variance, as mean_std's
    out = {}
    for group, points in sums.items():
        out[group] = []
        for x in sorted(points):
            n, first, second = points[x]
            mean = first / n
            out[group].append((x, mean, math.sqrt(max(0.0, second / n - mean * mean)), int(n)))
    return out


def taught_success_curve(run: Run, episodes: int = 5) -> SeedCurve:
    """A run's curve with the success of its taught episodes in place of its evaluations.

    At each evaluation step: ``(step, cumulative corrections, mean success of the last
    ``episodes`` training episodes that ended by then)``; steps before the run's first
    ``episodes`` episodes ended have no point. Training episodes are the ones the teacher
    watched and corrected while the policy learned. That is what the thesis measured on the
    real robot (section 5.2): every episode of its 60 and 40 minutes was taught (165
    episodes of about 20 s fill 55 of the 60 minutes, 65 of about 36 s fill 39 of the 40),
    and "the learning is evaluated every five episodes".
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    table = sorted(scalars(run, prefix="episode/").items())
    ended = [step for step, row in table if "success" in row]  # in step order
    success = [row["success"] for _, row in table if "success" in row]
    curve: SeedCurve = []
    for step, row in sorted(scalars(run, prefix="eval/").items()):
        if "cumulative_corrections" not in row:
            continue
        n = bisect.bisect_right(ended, step)  # the episodes that ended by this step
        if n >= episodes:
            window = success[n - episodes : n]
            curve.append((step, row["cumulative_corrections"], sum(window) / episodes))
    return curve
