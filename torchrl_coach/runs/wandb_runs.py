"""Reading W&B runs back without an account: offline run files and CSV exports.

``logger=wandb`` without credentials writes each run as
``<run folder>/wandb/offline-run-<date>-<id>/run-<id>.wandb``, the records the W&B
SDK would upload (config, history rows, metric definitions, artifacts). They are
read here (:func:`read_wandb_file`: the file's record log, then W&B's own protobuf
``Record`` for each record), so that
``recipes/plot.py`` draws the thesis' figures from W&B runs, and the tests check
what a run holds. An online user exports the same from the W&B interface: the runs
table as CSV (one row per run, its config columns) and a chart's data as CSV (one
column per run and metric); :func:`read_wandb_csv` reads the pair.
"""

from __future__ import annotations

import csv
import json
import math
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_coach.runs.tracking import STEP_KEY, unflatten


@dataclass(eq=False)  # compared (and cached) by identity, like the run folders
class WandbRun:
    """One W&B run: its fields, config columns, history rows and artifacts."""

    id: str
    name: str = ""
    project: str = ""
    group: str = ""
    job_type: str = ""
    tags: list[str] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    #: ``{metric: its step metric}`` from ``define_metric`` (``None``: a step metric itself)
    metrics: dict[str, str | None] = field(default_factory=dict)
    #: ``{"name", "type", "aliases", "metadata", "files": {name: local path}}`` per artifact
    artifacts: list[dict[str, Any]] = field(default_factory=list)
    source: str = ""

    def nested_config(self) -> DictConfig:
        """The run's config as the recipes wrote it (``method.name``, ``env.name``, ...)."""
        return OmegaConf.create(unflatten(self.config))

    def scalars(self, prefix: str = "") -> dict[int, dict[str, float]]:
        """``{step: {metric: value}}`` of the numbers under ``prefix``, as ``read_scalars``.

        The row's ``step`` comes along as ``step`` (the CSV logs hold ``eval/step``).
        """
        table: dict[int, dict[str, float]] = defaultdict(dict)
        for row in self.history:
            if STEP_KEY not in row:
                continue
            step = int(row[STEP_KEY])
            for key, value in row.items():
                if key.startswith(prefix) and _is_number(value) and not key.startswith("_"):
                    table[step][key[len(prefix) :]] = float(value)
            if prefix and table.get(step):
                table[step].setdefault(STEP_KEY, float(step))
        return dict(sorted(table.items()))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _item_key(item: Any) -> str:
    return item.key or "/".join(item.nested_key)


# The layout of a ``.wandb`` file: a 7-byte header (ident, magic, version), then
# LevelDB's log format (32 KiB blocks of records, each with a 7-byte header: CRC-32,
# length, type; a record longer than its block's rest is split FIRST/MIDDLE/LAST).
# Written out here because the SDK dropped its Python reader
# (``wandb.sdk.internal.datastore``) in 0.31, when its Go core took over the files.
_WANDB_IDENT, _WANDB_MAGIC = b":W&B", 0xBEE1
_BLOCK, _HEADER = 32768, 7
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4


def _log_records(data: bytes, path: Path) -> list[bytes]:
    """The records of a ``.wandb`` file's bytes (a run still writing may end mid-record)."""
    ident, magic, version = struct.unpack("<4sHB", data[:_HEADER])
    if ident != _WANDB_IDENT or magic != _WANDB_MAGIC or version != 0:
        raise ValueError(f"{path}: not a W&B run file (header {data[:_HEADER]!r}).")
    records, parts, pos = [], [], _HEADER
    while pos + _HEADER <= len(data):
        left_in_block = _BLOCK - pos % _BLOCK
        if left_in_block < _HEADER:  # a block's zero trailer: the next record starts a block
            pos += left_in_block
            continue
        checksum, length, kind = struct.unpack("<IHB", data[pos : pos + _HEADER])
        chunk = data[pos + _HEADER : pos + _HEADER + length]
        if len(chunk) < length:
            break  # cut off while being written
        if zlib.crc32(chunk, zlib.crc32(bytes([kind]))) != checksum:
            raise ValueError(f"{path}: a record at byte {pos} fails its checksum.")
        pos += _HEADER + length
        if kind == _FULL:
            records.append(chunk)
        elif kind == _FIRST:
            parts = [chunk]
        elif kind == _MIDDLE:
            parts.append(chunk)
        elif kind == _LAST:
            records.append(b"".join([*parts, chunk]))
            parts = []
        else:
            raise ValueError(f"{path}: unknown record type {kind} at byte {pos}.")
    return records


def _records(path: Path):
    from wandb.proto import wandb_internal_pb2

    for data in _log_records(path.read_bytes(), path):
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        yield record


def read_wandb_file(path: str | Path) -> WandbRun:
    """A ``run-<id>.wandb`` file (or the ``offline-run-*`` folder holding it)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("run-*.wandb"))
        if not files:
            raise FileNotFoundError(f"no run-*.wandb file in {path}")
        path = files[0]
    run = WandbRun(id="", source=str(path))
    for record in _records(path):
        kind = record.WhichOneof("record_type")
        if kind == "run":
            r = record.run
            run.id, run.project, run.name = r.run_id, r.project, r.display_name
            run.group, run.job_type, run.tags = r.run_group, r.job_type, list(r.tags)
            _update_config(run, r.config)
        elif kind == "config":
            _update_config(run, record.config)
        elif kind == "history":
            run.history.append(
                {_item_key(i): json.loads(i.value_json) for i in record.history.item}
            )
        elif kind == "metric":
            m = record.metric
            if m.name:
                run.metrics[m.name] = m.step_metric or None
        elif kind == "artifact":
            a = record.artifact
            run.artifacts.append(
                {
                    "name": a.name,
                    "type": a.type,
                    "aliases": list(a.aliases),
                    "metadata": json.loads(a.metadata) if a.metadata else {},
                    "files": {c.path: c.local_path for c in a.manifest.contents},
                }
            )
    return run


def _update_config(run: WandbRun, config: Any) -> None:
    for item in config.update:
        key = _item_key(item)
        if key != "_wandb":
            run.config[key] = json.loads(item.value_json)
    for item in config.remove:
        run.config.pop(_item_key(item), None)


def find_wandb_runs(root: str | Path) -> list[WandbRun]:
    """Every W&B run written under ``root``, one per run id.

    A resumed run (``resume=<run folder>``) writes a second offline folder under the
    same id; its rows are appended to the first's, a step logged again replacing the
    earlier row (as the CSV logs keep the rows up to the checkpoint).
    """
    by_id: dict[str, WandbRun] = {}
    files = sorted(Path(root).rglob("run-*.wandb"), key=lambda p: p.parent.name)
    for path in files:
        run = read_wandb_file(path)
        first = by_id.setdefault(run.id, run)
        if first is not run:
            steps = {row.get(STEP_KEY) for row in run.history}
            first.history = [r for r in first.history if r.get(STEP_KEY) not in steps]
            first.history += run.history
            first.config.update(run.config)
            first.metrics.update(run.metrics)
            first.artifacts += run.artifacts
    return list(by_id.values())


def read_wandb_csv(runs_table: str | Path, charts: list[str | Path]) -> list[WandbRun]:
    """Runs from W&B's CSV exports: the runs table and any number of charts.

    ``runs_table``: the runs table exported as CSV (a ``Name`` column, the config
    columns ``method``, ``env.name``, ``error_magnitude``, ... and summaries). Each
    chart: a line plot's data exported as CSV, ``step`` (the x-axis) in the first
    column and a column ``<run name> - <metric>`` per run (``__MIN``/``__MAX``
    columns, which W&B adds for sampled points, are left out). The charts to export
    for the figures: ``eval/success_rate``, ``eval/cumulative_corrections``,
    ``episode/feedback_rate`` and ``episode/index``.
    """
    runs: dict[str, WandbRun] = {}
    with Path(runs_table).open(newline="") as f:
        for row in csv.DictReader(f):
            if "Name" not in row:
                raise ValueError(f"{runs_table}: no Name column; is it W&B's runs table?")
            config = {k: _parse_cell(v) for k, v in row.items() if k and v not in (None, "")}
            runs[row["Name"]] = WandbRun(
                id=str(row.get("ID", row["Name"])),
                name=row["Name"],
                group=str(row.get("Group", "")),
                job_type=str(row.get("Job Type", "")),
                config=config,
                source=str(runs_table),
            )
    rows: dict[tuple[str, int], dict[str, Any]] = {}
    for chart in charts:
        with Path(chart).open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader)
            for line in reader:
                if not line or line[0] == "":
                    continue
                step = int(float(line[0]))
                for column, cell in zip(header[1:], line[1:]):
                    name, sep, metric = column.rpartition(" - ")
                    if not sep or metric.endswith(("__MIN", "__MAX")) or cell == "":
                        continue
                    if name not in runs:
                        raise ValueError(
                            f"{chart}: column {column!r} names run {name!r}, "
                            f"which is not in the runs table {runs_table}."
                        )
                    value = float(cell)
                    if math.isfinite(value):
                        row = rows.setdefault((name, step), {STEP_KEY: step})
                        row[metric] = value
    for (name, _), row in sorted(rows.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        runs[name].history.append(row)
    return list(runs.values())


def _parse_cell(text: str) -> Any:
    """A runs-table cell: numbers, lists and ``null`` as JSON, anything else as text."""
    try:
        return json.loads(text)
    except ValueError:
        return text
