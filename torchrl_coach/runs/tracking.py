"""Metrics through TorchRL's loggers, and reading them back as one table.

Every run writes TorchRL's ``CSVLogger`` files (the results tables are built from
them); with ``logger=wandb`` it is also a Weights & Biases run made the way W&B is
used to compare settings (docs/tracking.md):

* the resolved config, flattened, is the run's config (``method``, ``env.name``,
  ``observation``, ``error_magnitude``, ``buffer_size``, ``seed``, ``teacher.*``,
  ``versions.*``: columns of the runs table);
* the runs of one grid cell (task, method, condition) share a group, the seed is in
  the run's name and ``job_type`` is ``train``, ``teach`` or ``eval``;
* the training step is the x-axis (``step``) of every metric, one history row per step;
* at the end the final ``models.pt`` (and a teaching session's corrections buffer) is
  logged as an artifact.
"""

from __future__ import annotations

import csv
import math
import netrc
import os
import re
import secrets
import string
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger
from torchrl.record.loggers.csv import CSVLogger
from torchrl.record.loggers.wandb import WandbLogger

#: Folder of a run where TorchRL's CSVLogger writes (``<run>/logs/scalars/*.csv``).
LOG_SUBDIR = "logs"
#: Prefix of a many-seeds run folder's own metrics: the aggregate across its seeds
#: (``<run>/logs/scalars/aggregate/*.csv``; the seeds log in ``<run>/seed_<s>/logs``).
AGGREGATE_PREFIX = "aggregate/"
#: The W&B metric every other metric is plotted against: the training step ``t``.
STEP_KEY = "step"
JOB_TYPES = ("train", "teach", "eval")
MODELS_FILE = "models.pt"
#: Where a W&B run's id is kept, so that ``resume=<run folder>`` continues that W&B run.
WANDB_ID_FILE = "wandb_run_id"
# W&B's limits (wandb.init refuses longer ones, after the run has started to be built)
_MAX_GROUP, _MAX_TAG = 128, 64
# Config keys whose W&B column has another name: ``method`` is the one setting of its group.
_COLUMN_NAMES = {"method.name": "method"}


def _wandb_credentials() -> bool:
    if os.environ.get("WANDB_API_KEY"):
        return True
    try:
        return netrc.netrc().authenticators("api.wandb.ai") is not None
    except (FileNotFoundError, netrc.NetrcParseError):
        return False


def _format_e(value: Any) -> str:
    if OmegaConf.is_list(value) or isinstance(value, (list, tuple)):
        return "-".join(str(float(v)) for v in value)
    return str(float(value))


def cell_name(cfg: DictConfig) -> str:
    """The grid cell of a run, ``<task>/<method>/e<e>_K<K>[_<observation>]``.

    The layout of a multirun's folders (``configs/experiment/fig5_*.yaml``); the
    observation is named for Meta-World only (the KUKA tasks have one).
    """
    task = str(cfg.env.name).replace("_", "-")
    condition = f"e{_format_e(cfg.error_magnitude)}_K{cfg.buffer_size}"
    if not task.startswith("kuka"):
        condition += f"_{cfg.observation}"
    return f"{task}/{cfg.method.name}/{condition}"


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"teacher": {"alpha": 0.9}}`` -> ``{"teacher.alpha": 0.9}`` (lists stay values)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, prefix=f"{name}."))
        else:
            out[_COLUMN_NAMES.get(name, name)] = value
    return out


def unflatten(columns: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`flatten`: a W&B run's config back as the nested config."""
    names = {v: k for k, v in _COLUMN_NAMES.items()}
    out: dict[str, Any] = {}
    for column, value in columns.items():
        *parents, leaf = names.get(column, column).split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def config_columns(cfg: DictConfig, *, seed: int, job_type: str) -> dict[str, Any]:
    """The W&B config of a run: its resolved config, flattened, with its own seed."""
    import tensordict
    import torch
    import torchrl

    import torchrl_coach

    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("logger", None)  # project, group, tags: the run's own fields in W&B
    columns = flatten(data)
    columns["seed"] = int(seed)  # of this run, also among many seeds in one process
    columns["job_type"] = job_type
    columns["versions.torchrl_coach"] = torchrl_coach.__version__
    columns["versions.torchrl"] = torchrl.__version__
    columns["versions.tensordict"] = tensordict.__version__
    columns["versions.torch"] = torch.__version__
    return columns


def logger_problems(cfg: DictConfig) -> list[str]:
    """What is wrong with the ``logger.*`` settings of a W&B run (empty: nothing)."""
    if cfg.logger.get("backend") != "wandb":
        return []
    log, problems = cfg.logger, []
    if not isinstance(log.get("project"), str) or not log.project:
        problems.append(f"logger.project={log.get('project')!r}: must be a non-empty name.")
    for key in ("entity", "group"):
        value = log.get(key)
        if value is not None and (not isinstance(value, str) or not value):
            problems.append(f"logger.{key}={value!r}: must be a non-empty name or null.")
    group = log.get("group")
    if isinstance(group, str) and len(group) > _MAX_GROUP:
        problems.append(f"logger.group={group!r}: W&B takes at most {_MAX_GROUP} characters.")
    tags = log.get("tags", [])
    if not (OmegaConf.is_list(tags) or isinstance(tags, list)):
        problems.append(f"logger.tags={tags!r}: must be a list, e.g. logger.tags=[fig5_1].")
    else:
        for tag in tags:
            if not isinstance(tag, str) or not 0 < len(tag) <= _MAX_TAG:
                problems.append(f"logger.tags: {tag!r} must be text of 1 to {_MAX_TAG} characters.")
    if log.get("offline", "auto") not in ("auto", True, False):
        problems.append(f"logger.offline={log.offline!r}: choose auto, true or false.")
    return problems


def artifact_name(text: str) -> str:
    """A W&B artifact name (letters, digits, ``-``, ``_``, ``.``) made from ``text``."""
    return re.sub(r"[^\w.-]+", "-", text).strip("-")


class CoachWandbLogger(WandbLogger):
    """TorchRL's ``WandbLogger`` with the training step as every metric's x-axis.

    TorchRL gives each prefix its own step metric (``eval/step``, ``episode/step``);
    one axis, ``step``, lets a chart hold episode and evaluation metrics together and
    lines up runs of one group. The metrics of one step (an episode's end, the
    evaluation and its video) are gathered and go to W&B as one history row when the
    step changes or the run ends, rather than one row per ``log_scalar`` call.
    ``step`` is a metric of its own (W&B's ``define_metric``), so a resumed run that
    logs a step again does not clash with W&B's monotonic internal step.

    Args:
        *args, **kwargs: TorchRL's ``WandbLogger`` (``wandb.init`` keywords included).
        artifact: name of the ``model`` artifact :meth:`finish` logs.
        artifact_config: the run's config as YAML, saved in that artifact beside
            ``models.pt`` so ``recipes/evaluate.py`` runs on the downloaded folder.
    """

    def __init__(
        self, *args: Any, artifact: str = "models", artifact_config: str = "", **kwargs: Any
    ) -> None:
        self._row: dict[str, Any] = {}
        self._row_step: int | None = None
        self.artifact = artifact
        self.artifact_config = artifact_config
        super().__init__(*args, **kwargs)

    @staticmethod
    def _step_key(name: str) -> str:
        return STEP_KEY

    def log_scalar(self, name: str, value: float, step: int | None = None, **kwargs: Any) -> None:
        self.log_metrics({name: value}, step=step)

    def log_metrics(
        self, metrics: dict[str, Any], step: int | None = None, **kwargs: Any
    ) -> dict[str, Any]:
        if step is None:
            raise ValueError("metrics of a run are logged at a training step (step=None given).")
        if self._row_step is not None and int(step) != self._row_step:
            self.flush()
        self._row_step = int(step)
        # "eval/step" and the like repeat the row's step, already the "step" column
        self._row.update({k: v for k, v in metrics.items() if not self._is_step_key(k)})
        return metrics

    def flush(self) -> None:
        """Sends the gathered metrics of the current step as one W&B history row."""
        if self._row:
            self._log_payload(self._row, step=self._row_step)
        self._row = {}

    def log_model(self, models: Path) -> None:
        """``models.pt`` (with the run's ``config.yaml``) as an artifact of type ``model``."""
        import wandb

        from torchrl_coach.runs.checkpoint import load_checkpoint

        _, meta = load_checkpoint(models)
        step = self._step_registry.get(STEP_KEY)
        art = wandb.Artifact(self.artifact, type="model", metadata={**meta, "step": step})
        art.add_file(str(models), name=MODELS_FILE)
        with art.new_file("config.yaml") as f:
            f.write(self.artifact_config)
        aliases = ["latest"] + ([f"step{step}"] if step is not None else [])
        self.experiment.log_artifact(art, aliases=aliases)

    def log_corrections(self, snapshot: Path, metadata: dict[str, Any]) -> None:
        """A corrections buffer dumped by TorchRL (``buffer.dumps``) as a ``dataset``
        artifact; ``make_correction_buffer(K).loads(folder)`` reads the download."""
        import wandb

        art = wandb.Artifact(f"{self.artifact}-corrections", type="dataset", metadata=metadata)
        art.add_dir(str(snapshot))
        self.experiment.log_artifact(art, aliases=["latest"])

    def finish(self) -> None:
        """Flushes the last row, logs the final ``models.pt`` if saved, ends the run."""
        self.flush()
        models = Path(self.save_dir) / MODELS_FILE
        if models.is_file():
            self.log_model(models)
        self.experiment.finish()


def _wandb_run_id(run_dir: Path, resumed: bool) -> str:
    path = run_dir / WANDB_ID_FILE
    if resumed and path.is_file():
        return path.read_text().strip()
    # W&B's own id maker is not public API; its ids are 8 lower-case letters and digits
    run_id = "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))
    path.write_text(run_id)
    return run_id


def make_wandb_logger(
    cfg: DictConfig, run_dir: Path, name: str, *, seed: int, job_type: str
) -> CoachWandbLogger:
    """The W&B run of one seed: config, group, name, job type, tags, project, entity."""
    if job_type not in JOB_TYPES:
        raise ValueError(f"job_type={job_type!r}: choose one of {list(JOB_TYPES)}.")
    problems = logger_problems(cfg)
    if problems:
        raise ValueError("invalid configuration:\n  - " + "\n  - ".join(problems))
    offline = cfg.logger.get("offline", "auto")
    if offline == "auto":
        offline = not _wandb_credentials()
    group = cfg.logger.get("group") or cell_name(cfg)
    # A session of a person is known by when it started; a training by its seed.
    display = f"{group}/{name}" if job_type == "teach" else f"{group}/seed{seed}"
    # the config that trains this one seed alone (what recipes/evaluate.py reads)
    per_seed = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    per_seed.seed = int(seed)
    if "num_seeds" in per_seed:
        per_seed.num_seeds = 1
    run_dir.mkdir(parents=True, exist_ok=True)
    logger = CoachWandbLogger(
        exp_name=display,
        offline=bool(offline),
        save_dir=str(run_dir),
        id=_wandb_run_id(run_dir, resumed=bool(cfg.get("resume"))),
        project=cfg.logger.project,
        entity=cfg.logger.get("entity"),
        group=group,
        job_type=job_type,
        tags=list(cfg.logger.get("tags") or []),
        log_env_packages=False,  # the versions that matter are config columns
        # many seeds in one process: one W&B run each, side by side
        reinit="create_new",
        artifact=artifact_name(f"{job_type}-{group}-seed{seed}"),
        artifact_config=OmegaConf.to_yaml(per_seed),
    )
    logger.log_hparams(config_columns(cfg, seed=seed, job_type=job_type))
    return logger


def make_loggers(
    cfg: DictConfig,
    run_dir: str | Path,
    name: str,
    *,
    seed: int | None = None,
    job_type: str = "train",
    csv_only: bool = False,
) -> list[Logger]:
    """CSV always (the results tables are built from it); W&B too with ``logger=wandb``.

    ``seed`` is the run's seed (default ``cfg.seed``; each run's own among many
    seeds in one process); ``job_type`` tells W&B training, teaching and evaluation apart.
    ``csv_only=True`` leaves W&B out whatever ``logger`` says: the many-seeds folder's
    aggregate across seeds, since in W&B each seed is a run of the cell's group and the
    group's mean and spread are W&B's own (another run in the group would count as a seed).
    """
    run_dir = Path(run_dir)
    # CSVLogger puts its files under log_dir/exp_name; exp_name="logs" gives <run>/logs.
    loggers: list[Logger] = [CSVLogger(exp_name=LOG_SUBDIR, log_dir=str(run_dir))]
    if cfg.logger.backend == "wandb" and not csv_only:
        seed = int(cfg.seed) if seed is None else int(seed)
        loggers.append(make_wandb_logger(cfg, run_dir, name, seed=seed, job_type=job_type))
    return loggers


def log_metrics(loggers: list[Logger], metrics: dict[str, Any], step: int) -> None:
    """The metrics of training step ``step``, to every logger of a run."""
    values = {name: float(value) for name, value in metrics.items()}
    for logger in loggers:
        logger.log_metrics(values, step=step)


def episode_metrics(
    index: int, length: int, corrections: int, success: bool | float
) -> dict[str, float]:
    """What every loop logs when an episode ends (at the step that ended it).

    Args:
        index: the episode's number, counted from 1 over the run.
        length: its steps.
        corrections: the steps of it with feedback ``h != 0`` (DAgger's expert labels
            every step: ``corrections=length``).
        success: whether the task's success flag was raised.

    ``episode/feedback_rate`` is the percentage of the episode's steps that were corrected.
    """
    return {
        "episode/feedback_rate": 100.0 * corrections / max(1, length),  # a 0-step episode: 0
        "episode/success": float(success),
        "episode/length": float(length),
        "episode/index": float(index),
    }


def eval_metrics(
    step: int,
    episode: int,
    evaluation: Mapping[str, float],
    *,
    feedback_rate: float,
    corrections: int,
    buffer_size: int,
    wall_time: float,
    losses: Mapping[str, float],
    teacher: Mapping[str, float],
) -> dict[str, float]:
    """What a training loop (one run or each of many) logs at an evaluation, under ``eval/``.

    Args:
        step, episode: the training step and the episodes finished by then.
        evaluation: :func:`~torchrl_coach.runs.experiment.evaluate`'s result.
        feedback_rate: the percentage of the steps since the last evaluation that were
            corrected.
        corrections, buffer_size: the corrections received so far and held now.
        wall_time: seconds since the loop started.
        losses: the mean of each loss since the last evaluation; a NaN (the many-seeds
            updater's mark of "no such update in this interval") is left out, as the
            single run leaves out a loss it did not compute.
        teacher: the teacher's own columns (``feedback_probability``, teacher.noise's counts).
    """
    values = {
        "step": step,
        "episode": episode,
        **evaluation,
        "feedback_rate": feedback_rate,
        "cumulative_corrections": corrections,
        "buffer_size": buffer_size,
        **teacher,
        **{k: v for k, v in losses.items() if not math.isnan(v)},
        "wall_time": wall_time,
    }
    return eval_columns(values)


def eval_columns(evaluation: Mapping[str, float]) -> dict[str, float]:
    """:func:`~torchrl_coach.runs.experiment.evaluate`'s results as :func:`eval_metrics`
    logs them, for a row whose other columns were taken before the results came in."""
    return {f"eval/{k}": float(v) for k, v in evaluation.items()}


def log_corrections(loggers: list[Logger], snapshot: Path | None, **metadata: Any) -> None:
    """A teaching session's corrections buffer (a ``buffer.dumps`` folder) to W&B."""
    if snapshot is None:
        return
    for logger in loggers:
        if isinstance(logger, CoachWandbLogger):
            logger.log_corrections(Path(snapshot), metadata)


def finish(loggers: list[Logger]) -> None:
    """Ends a run's loggers; a W&B run logs its last row and ``models.pt`` first."""
    for logger in loggers:
        if isinstance(logger, CoachWandbLogger):
            logger.finish()
        elif hasattr(getattr(logger, "experiment", None), "finish"):  # another W&B logger
            logger.experiment.finish()


def discard_rows_after(root: str | Path, step: int) -> int:
    """Drops the CSV log rows past ``step`` under ``root`` (its run's and its seeds' logs).

    A run resumed from its checkpoint at ``step`` repeats the steps after it, but not the
    same episodes (its envs start new ones), so the rows the stopped run wrote past its
    checkpoint would stay beside the new run's: episodes counted twice, and steps of a
    trajectory that was thrown away. Each file is rewritten through a temporary file, so a
    crash leaves it whole, old or new. Returns how many rows were dropped.
    """
    dropped = 0
    for path in sorted(Path(root).rglob(f"{LOG_SUBDIR}/scalars/**/*.csv")):
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
        kept = [r for r in rows if len(r) != 2 or int(float(r[0])) <= step]
        if len(kept) == len(rows):
            continue
        dropped += len(rows) - len(kept)
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            csv.writer(f).writerows(kept)
        os.replace(tmp, path)
    return dropped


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
