"""Resumable grids: a Hydra multirun into a fixed sweep directory, one folder per cell.

The experiment configs of chapter 5 (``configs/experiment/fig5_*.yaml``) set a ``grid:`` node
and a sweep directory without a timestamp, so that running a figure again finds the cells it
already ran. Each job (cell) of the multirun then, in ``recipes/train.py``:

* skips the cell when its aggregate is already in ``grid.results_dir`` or its folder holds a
  finished training (its last evaluation at ``total_steps``);
* continues a stopped cell from its last checkpoint (the recipe's ``resume=``);
* trains a new cell otherwise;

and :class:`PublishCell` (a Hydra callback, run at the end of every job) writes a finished
cell's tables to ``<grid.results_dir>/<grid.figure>/<task>/<method>/<cell>``:

* ``<cell>.csv``: across seeds, the success rate and cumulative corrections per evaluation step
  and the feedback rate per training episode (Annex B), as ``recipes/plot.py`` aggregates them
  (``curve, task, method, condition, step, mean, std, seeds``; ``step`` is the episode index
  for the feedback curve);
* ``<cell>_final.csv``: the row of ``recipes/plot.py``'s final table;
* ``<cell>_seeds.csv``: every seed's evaluations (for intervals over seeds);
* ``<cell>.yaml``: the cell's configuration (which teacher ran, how many seeds, ...), not
  where it was published (:func:`published_settings`).

A cell folder or published aggregate made with other settings is refused, naming the settings
that differ, rather than resumed or skipped. Hydra's launchers run the jobs (the basic launcher:
one after the other, in the sweep's order); nothing here schedules.
"""

from __future__ import annotations

import csv
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from torchrl_coach.runs import results
from torchrl_coach.runs.tracking import AGGREGATE_PREFIX, read_scalars
from torchrl_coach.settings import teacher_as_saved

log = logging.getLogger(__name__)

#: Settings that may differ between the runs of one cell (how it is run, not what is run).
#: (``best`` only routes fig5_3's e and K, which are compared themselves; ``logger`` and
#: ``video`` say where results are written and shown, which changes no tensor of the training;
#: ``overlap``, ``eval_worker``, ``update_threads``, ``envs_in_process``: the same tensors,
#: tests/test_vectorized_steps.py, tests/test_evaluations.py, tests/test_run_shards.py.)
NOT_THE_EXPERIMENT = (
    "progress", "resume", "num_threads", "batched_env", "checkpoint", "grid", "best",
    "logger", "video", "overlap", "eval_worker", "update_threads", "envs_in_process",
)  # fmt: skip
#: Evaluation columns of ``<cell>_seeds.csv``.
SEED_COLUMNS = (
    "success_rate",
    "return",
    "episode_length",
    "feedback_rate",
    "cumulative_corrections",
    "buffer_size",
    "feedback_probability",
    "teacher_wrong_corrections",  # with teacher.noise (torchrl_coach/teachers/noise.py)
    "teacher_wrong_correction_steps",
    "teacher_missed",
)


def experiment_settings(cfg: DictConfig) -> dict[str, Any]:
    """What defines a cell's training: the config without ``hydra`` and :data:`NOT_THE_EXPERIMENT`."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    if plain.get("teacher") is not None:  # a cell made before a teacher setting existed
        plain["teacher"] = teacher_as_saved(plain["teacher"])
    if plain.get("human_model_feedback") == "continuous":  # what cells made before it ran
        del plain["human_model_feedback"]
    return {k: v for k, v in plain.items() if k not in NOT_THE_EXPERIMENT and k != "hydra"}


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b), key=str):
            out += _differences(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [f"{prefix[:-1]}: {a!r} there, {b!r} now"]


@dataclass
class GridCell:
    """One cell of a grid: its run folder and where its aggregate is published."""

    run_dir: Path
    cfg: DictConfig

    @property
    def name(self) -> str:
        return self.run_dir.name

    @property
    def results_base(self) -> Path:
        """``<results_dir>/<figure>/<task>/<method>/<cell>`` (add the suffixes)."""
        grid = self.cfg.grid
        task, method = str(self.cfg.env.name).replace("_", "-"), str(self.cfg.method.name)
        return Path(str(grid.results_dir)) / str(grid.figure) / task / method / self.name

    def result_file(self, suffix: str) -> Path:
        """``<results_base><suffix>`` (cell names hold dots: no ``Path.with_suffix``)."""
        base = self.results_base
        return base.with_name(base.name + suffix)

    def _check_same(self, path: Path, what: str) -> None:
        there = experiment_settings(OmegaConf.load(path))
        differ = _differences(there, experiment_settings(self.cfg))
        if differ:
            raise ValueError(
                f"grid cell {self.run_dir}: {what} {path} was made with other settings "
                f"({'; '.join(differ)}). Give the grid another hydra.sweep.dir and "
                "grid.results_dir, or remove that cell."
            )

    def published(self) -> bool:
        """Whether this cell's aggregate is already in the results folder (same settings)."""
        path = self.result_file(".yaml")
        if not (path.is_file() and self.result_file(".csv").is_file()):
            return False
        self._check_same(path, "the published aggregate")
        return True

    def trained_steps(self) -> int | None:
        """The step of the folder's last evaluation; None where it holds no run of this cell."""
        path = self.run_dir / "config.yaml"
        if not path.is_file():
            return None
        self._check_same(path, "the run folder")
        # a single run's evaluations, or the aggregate a many-seeds run logs at each of its
        steps = set(read_scalars(self.run_dir, prefix="eval/"))
        steps |= set(read_scalars(self.run_dir, prefix=AGGREGATE_PREFIX))
        legacy = self.run_dir / "aggregate.csv"  # the table many-seeds folders used to hold
        if legacy.is_file():  # (resumed by today's code, its later steps are in the logs)
            with legacy.open(newline="") as f:
                steps |= {int(float(row["step"])) for row in csv.DictReader(f)}
        return max(steps, default=0)

    def finished(self) -> bool:
        return (self.trained_steps() or 0) >= int(self.cfg.total_steps)

    def started(self) -> bool:
        """A stopped cell: a checkpoint of an unfinished training."""
        return (self.run_dir / "checkpoint.pt").is_file() and not self.finished()

    def publish(self) -> Path:
        """Writes the cell's tables next to each other (see the module's docstring)."""
        base = self.results_base
        base.parent.mkdir(parents=True, exist_ok=True)
        # Fresh reads: in a multirun one process runs many cells, and a cell's files change
        # while it trains.
        results.scalars.cache_clear()
        results.run_config.cache_clear()
        runs = results.find_runs([self.run_dir])
        curves = {
            "success_rate": results.aggregate(runs, "eval/", "success_rate"),
            "cumulative_corrections": results.aggregate(runs, "eval/", "cumulative_corrections"),
            "feedback_rate": results.aggregate(runs, "episode/", "feedback_rate", x="index"),
        }
        tmp = self.result_file(".csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["curve", *results.CURVE_COLUMNS])
            for curve, table in curves.items():
                writer.writerows([curve, *row] for row in results.curve_rows(table))
        results.write_final(runs, self.result_file("_final.csv"))
        self._write_seeds(runs, self.result_file("_seeds.csv"))
        OmegaConf.save(published_settings(self.cfg), self.result_file(".yaml"))
        # The aggregate last, renamed into place: its presence marks the cell as published.
        tmp.replace(self.result_file(".csv"))
        log.info("grid cell %s: aggregate written to %s", self.name, self.result_file(".csv"))
        return self.result_file(".csv")

    def _write_seeds(self, runs: list[Path], path: Path) -> None:
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["seed", "step", *SEED_COLUMNS])
            for run in runs:
                seed = results.seed_of(run)
                for step, row in results.scalars(run, prefix="eval/").items():
                    writer.writerow([seed, step, *(row.get(c, "") for c in SEED_COLUMNS)])


def published_settings(cfg: DictConfig) -> DictConfig:
    """The run config a published ``<cell>.yaml`` records: resolved, without ``hydra`` and
    without ``grid.results_dir``.

    The results folder is where the file itself lies; recorded, it would be the path of the
    machine the cell ran on, wrong wherever the results are read (a clone, a copy, a cluster).
    """
    settings = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    settings = OmegaConf.create(OmegaConf.to_container(settings, resolve=True))
    if "grid" in settings:
        settings.grid.pop("results_dir", None)
    return settings


def grid_cell(cfg: DictConfig, run_dir: str | Path, *, multirun: bool) -> GridCell | None:
    """The cell ``run_dir`` of the grid ``cfg`` names.

    None where ``cfg`` has no ``grid:`` or outside a multirun (a single run of an experiment
    config goes to its own dated folder, not into the grid).
    """
    if not cfg.get("grid") or not multirun:
        return None
    for key in ("figure", "results_dir"):
        if not cfg.grid.get(key):
            raise ValueError(
                f"grid.{key} is not set; a grid config needs grid.figure and grid.results_dir."
            )
    return GridCell(Path(run_dir), cfg)


class PublishCell(Callback):
    """Hydra callback: at the end of a grid job, publish its cell if it has finished."""

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        if job_return.status != JobStatus.COMPLETED:
            return
        multirun = config.hydra.mode == RunMode.MULTIRUN
        cell = grid_cell(config, config.hydra.runtime.output_dir, multirun=multirun)
        if cell is not None and cell.finished():
            cell.publish()
