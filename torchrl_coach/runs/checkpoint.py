"""Checkpoints that are never half-written, are checked before use and run no code.

Every file this library writes (a run's ``checkpoint.pt`` and ``models.pt``, the
many-seed checkpoint, a teaching session's checkpoint) goes through
:func:`save_checkpoint` and is read back by :func:`load_checkpoint`, which
unpickles with ``torch.load(weights_only=True)``: tensors, and dicts, lists,
tuples, strings and numbers, nothing else. Run folders are what people share (a
colleague's policy, a teaching session to continue); a full unpickler would run
whatever a crafted file names. What is saved is therefore kept to those types
(random generator states are tensors, meta and counters plain dicts).

A file from elsewhere that holds other objects is refused, with the name of the
first one. One whose other objects are numpy arrays and scalars (as older checkpoints
held) can be rewritten in plain types, itself read without running code::

    python -m torchrl_coach.runs.checkpoint convert path/to/checkpoint.pt
"""

from __future__ import annotations

import argparse
import io
import os
import pickle
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

# The name of the file format, written in every file: not this module's import path (files
# written before the package had subpackages carry it too).
FORMAT = "torchrl_coach.checkpoint/1"
CONVERT_HINT = "python -m torchrl_coach.runs.checkpoint convert"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used here: unreadable, unsafe, foreign or from another setup."""


def save_checkpoint(path: str | Path, payload: Mapping[str, Any], meta: Mapping[str, Any]) -> Path:
    """Writes ``payload`` with its ``meta`` (task, dimensions...) atomically.

    The file is written next to its destination and renamed over it, so a
    process killed at any moment leaves either the previous checkpoint or the
    new one, never a truncated file.
    """
    return write_atomically(path, checkpoint_bytes(payload, meta))


def checkpoint_bytes(payload: Mapping[str, Any], meta: Mapping[str, Any]) -> bytes:
    """What :func:`save_checkpoint` writes, made now (a snapshot) to be written later."""
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "meta": dict(meta), "payload": dict(payload)}, buffer)
    return buffer.getvalue()


def write_atomically(path: str | Path, data: bytes) -> Path:
    """``data`` into ``path`` through a file beside it renamed over it (see above)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _safe_load(path: Path) -> Any:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        found = re.search(r"GLOBAL (\S+)", str(err))
        if found is None:  # a damaged or foreign file, not an object we refuse
            raise CheckpointError(f"{path} is not a readable checkpoint ({err}).") from err
        raise CheckpointError(
            f"refusing to load {path}: it holds a Python object ({found.group(1)}), where a "
            "torchrl_coach checkpoint holds only tensors and plain values; unpickling it "
            "could run code. Nothing was loaded. If you wrote this file yourself and trust "
            f"it, rewrite it in plain types with `{CONVERT_HINT} {path}`."
        ) from None
    except Exception as err:  # torch raises many kinds on a damaged file
        raise CheckpointError(f"{path} is not a readable checkpoint ({err}).") from err


def load_checkpoint(
    path: str | Path, expected_meta: Mapping[str, Any] | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Reads a checkpoint written by :func:`save_checkpoint`: ``(payload, meta)``.

    Raises :class:`CheckpointError` when the file is missing, unreadable, holds
    objects other than tensors and plain values (it is not unpickled), is not a
    checkpoint of this library, or when any entry of ``expected_meta`` differs
    from what the checkpoint was made with (another task, other dimensions).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}.")
    data = _safe_load(path)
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


class _NoGlobals(pickle.Unpickler):
    """Unpickles containers and numbers only (the ``restricting globals`` recipe of the
    ``pickle`` docs): any class or function a stream names is refused."""

    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"{module}.{name}")


def check_buffer_snapshot(folder: str | Path) -> None:
    """Refuses a TorchRL buffer snapshot (``buffer.dumps``) that could run code on load.

    ``ReplayBuffer.loads`` unpickles ``prefetch.pkl`` with the full unpickler, and
    TensorDict's memory-mapped loader reads ``*.pkl`` sidecars of non-tensor
    entries. The buffers here hold tensors only and no prefetch queue, so a
    snapshot may hold one ``prefetch.pkl`` of plain values (what TorchRL writes
    without a queue) and no other pickle.
    """
    folder = Path(folder)
    for pkl in sorted(folder.rglob("*.pkl")):
        if pkl != folder / "prefetch.pkl":
            raise CheckpointError(
                f"refusing to load the buffer {folder}: {pkl.name} is a pickle, where a "
                "corrections buffer holds only tensors; unpickling it could run code."
            )
        try:
            _NoGlobals(io.BytesIO(pkl.read_bytes())).load()
        except pickle.UnpicklingError as err:
            raise CheckpointError(
                f"refusing to load the buffer {folder}: {pkl.name} names a Python object "
                f"({err}) where TorchRL writes plain values; unpickling it could run code."
            ) from None
        except Exception as err:
            raise CheckpointError(f"{pkl} is not readable ({err}).") from err


def plain(value: Any) -> Any:
    """``value`` in the types :func:`load_checkpoint` accepts (numpy values become
    tensors or numbers, mappings dicts, sequences lists, other objects their ``str``)."""
    if isinstance(value, torch.Tensor | str | bytes | bool | int | float | None):
        return value
    if isinstance(value, torch.Generator):
        return value.get_state()
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value.copy())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {plain(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set):
        return [plain(v) for v in value]
    if hasattr(value, "state_dict"):
        return plain(value.state_dict())
    return str(value)


_NUMPY_CORE = getattr(np, "_core", None) or np.core  # numpy 2 renamed numpy.core
#: What :func:`convert` reads besides tensors and plain values: numpy arrays and scalars, as
#: older checkpoints held them. Rebuilding them runs no code of the file's choosing (an
#: object array's items pass through the same restricted unpickler).
NUMPY_GLOBALS = [
    np.ndarray,
    np.dtype,
    _NUMPY_CORE.multiarray._reconstruct,
    _NUMPY_CORE.multiarray.scalar,
    *{type(np.dtype(t)) for t in (np.bool_, np.int32, np.int64, np.float32, np.float64)},
]


def convert(path: str | Path) -> Path:
    """Rewrites a ``torch.save`` file holding numpy values as a checkpoint of plain values.

    Reads with ``weights_only=True``, numpy's array and scalar types allowed
    (:data:`NUMPY_GLOBALS`); a file naming any other class or function is refused, not run.
    numpy values are replaced by what :func:`plain` makes of them; the result is read back
    with :func:`load_checkpoint` before this returns.
    """
    path = Path(path)
    try:
        with torch.serialization.safe_globals(NUMPY_GLOBALS):
            data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        found = torch.serialization.get_unsafe_globals_in_checkpoint(path)
        allowed = {f"{g.__module__}.{g.__qualname__}" for g in NUMPY_GLOBALS}
        other = sorted(set(found) - allowed) or [str(err).splitlines()[0]]
        raise CheckpointError(
            f"{path} holds objects other than tensors, plain and numpy values "
            f"({', '.join(other)}); they are not unpickled, so it cannot be converted."
        ) from None
    if isinstance(data, Mapping) and data.get("format") == FORMAT:
        payload, meta = data["payload"], data["meta"]
    else:
        raise CheckpointError(
            f"{path} is not a torchrl_coach checkpoint (format {FORMAT}); nothing to convert."
        )
    save_checkpoint(path, plain(payload), plain(meta))
    load_checkpoint(path)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m torchrl_coach.runs.checkpoint",
        description="Rewrite a checkpoint holding numpy values in tensors and plain values.",
    )
    parser.add_argument("command", choices=["convert"])
    parser.add_argument("paths", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for path in args.paths:
        try:
            print(f"converted {convert(path)}")
        except CheckpointError as err:
            raise SystemExit(f"error: {err}") from None


if __name__ == "__main__":
    main()
