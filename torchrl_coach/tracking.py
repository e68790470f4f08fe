"""Metrics through TorchRL's loggers, and reading them back as one table."""

from __future__ import annotations

import csv
import netrc
import os
from collections import defaultdict
from pathlib import Path
from typing import Any

from omegaconf import DictConfig
from torchrl.record.loggers import Logger
from torchrl.record.loggers.csv import CSVLogger

#: Folder of a run where TorchRL's CSVLogger writes (``<run>/logs/scalars/*.csv``).
LOG_SUBDIR = "logs"


def _wandb_credentials() -> bool:
    if os.environ.get("WANDB_API_KEY"):
        return True
    try:
        return netrc.netrc().authenticators("api.wandb.ai") is not None
    except (FileNotFoundError, netrc.NetrcParseError):
        return False


def make_loggers(cfg: DictConfig, run_dir: str | Path, name: str) -> list[Logger]:
    """CSV always (the results tables are built from it); W&B too with ``logger=wandb``."""
    run_dir = Path(run_dir)
    # CSVLogger puts its files under log_dir/exp_name; exp_name="logs" gives <run>/logs.
    loggers: list[Logger] = [CSVLogger(exp_name=LOG_SUBDIR, log_dir=str(run_dir))]
    if cfg.logger.backend == "wandb":
        from torchrl.record.loggers.wandb import WandbLogger

        offline = cfg.logger.get("offline", "auto")
        if offline == "auto":
            offline = not _wandb_credentials()
        loggers.append(
            WandbLogger(
                exp_name=name,
                offline=bool(offline),
                save_dir=str(run_dir),
                project=cfg.logger.get("project", "torchrl_coach"),
                log_env_packages=False,
            )
        )
    return loggers


def log_metrics(loggers: list[Logger], metrics: dict[str, Any], step: int) -> None:
    for logger in loggers:
        for name, value in metrics.items():
            logger.log_scalar(name, float(value), step=step)


def finish(loggers: list[Logger]) -> None:
    for logger in loggers:
        experiment = getattr(logger, "experiment", None)
        if hasattr(experiment, "finish"):  # wandb: flush the offline run to disk
            experiment.finish()


def read_scalars(run_dir: str | Path, prefix: str = "") -> dict[int, dict[str, float]]:
    """``{step: {metric: value}}`` from the CSV files of a run (metrics under ``prefix``)."""
    root = Path(run_dir) / LOG_SUBDIR / "scalars"
    table: dict[int, dict[str, float]] = defaultdict(dict)
    for path in sorted(root.rglob("*.csv")):
        name = path.relative_to(root).with_suffix("").as_posix()
        if not name.startswith(prefix):
            continue
        with path.open() as f:
            for row in csv.reader(f):
                if len(row) == 2:
                    table[int(float(row[0]))][name[len(prefix) :]] = float(row[1])
    return dict(sorted(table.items()))
