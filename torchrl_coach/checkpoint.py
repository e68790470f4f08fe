"""Checkpoints that are never half-written and are checked before use."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

FORMAT = "torchrl_coach.checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used here: unreadable, foreign or from another setup."""


def save_checkpoint(path: str | Path, payload: Mapping[str, Any], meta: Mapping[str, Any]) -> Path:
    """Writes ``payload`` with its ``meta`` (task, dimensions...) atomically.

    The file is written next to its destination and renamed over it, so a
    process killed at any moment leaves either the previous checkpoint or the
    new one, never a truncated file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save({"format": FORMAT, "meta": dict(meta), "payload": dict(payload)}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_checkpoint(
    path: str | Path, expected_meta: Mapping[str, Any] | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Reads a checkpoint written by :func:`save_checkpoint`: ``(payload, meta)``.

    Raises :class:`CheckpointError` when the file is missing, unreadable, not a
    checkpoint of this library, or when any entry of ``expected_meta`` differs
    from what the checkpoint was made with (another task, other dimensions).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}.")
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises many kinds on a damaged file
        raise CheckpointError(f"{path} is not a readable checkpoint ({err}).") from err
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a torchrl_coach checkpoint (format {FORMAT}).")
    meta = data["meta"]
    for key, value in (expected_meta or {}).items():
        if meta.get(key) != value:
            raise CheckpointError(
                f"{path} was made with {key}={meta.get(key)!r}, this run has {key}={value!r}; "
                "refusing to load it."
            )
    return data["payload"], meta
