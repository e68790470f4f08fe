"""A teaching session's checkpoints: buffer snapshots on disk, then the checkpoint file.

Every ``checkpoint_every_s`` seconds, on quit, Ctrl-C and SIGTERM, the buffer is
dumped to a fresh snapshot folder and then the checkpoint (networks, optimizers,
counters, teacher statistics, the snapshot's name) is written atomically. A snapshot
is deleted only after a newer checkpoint names another, so after a SIGKILL at any
moment the last checkpoint and its snapshot are intact.
"""

from __future__ import annotations

import copy
import os
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from torchrl_coach.runs.checkpoint import (
    CheckpointError,
    check_buffer_snapshot,
    load_checkpoint,
    save_checkpoint,
)

CHECKPOINT_NAME = "checkpoint.pt"
BUFFER_DIR = "buffer"
#: The live memory-mapped storage of one process: ``buffer/live-<pid>-<time>``. Each process
#: gets its own (TorchRL will not load a snapshot over existing files); stale ones are
#: removed once a resume has succeeded.
LIVE_PREFIX = "live-"
SNAPSHOT_PREFIX = "snapshot-"
#: Marks a checkpoint as a teaching session's (a training run's is refused on resume).
SESSION_KIND = "teaching-session"


@dataclass
class SessionState:
    """The session's counters (checkpointed with the networks)."""

    step: int = 0  # training steps taken (all sessions of this run)
    episodes: int = 0  # training episodes ended (success, time-out or restart)
    successes: int = 0
    evaluations: int = 0
    last_eval_success: float | None = None
    taught_s: float = 0.0  # wall time spent teaching, pauses excluded
    resumes: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)  # one row per episode


class SnapshotsMixin:
    """Saving and restoring :class:`~torchrl_coach.teaching.session.TeachingSession`."""

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / CHECKPOINT_NAME

    def _maybe_checkpoint(self) -> None:
        if self._now() - self._last_checkpoint >= self.settings.checkpoint_every_s:
            self.save(reason="periodic", wait=False)

    def _snapshot_dir(self, seq: int) -> Path:
        return self.run_dir / BUFFER_DIR / f"{SNAPSHOT_PREFIX}{seq:06d}"

    def save(self, reason: str = "manual", *, wait: bool = True) -> Path:
        """Checkpoints the session: buffer snapshot first, then the checkpoint file.

        The buffer is dumped and the payload copied here (~5 ms); syncing the
        snapshot to disk and writing the file happen on a worker thread unless
        ``wait`` (quit, signals), so a periodic save does not hold up the view.
        The main thread never touches a snapshot again once dumped.
        """
        self._join_checkpoint()
        start = time.perf_counter()
        self._snapshot_seq += 1
        seq = self._snapshot_seq
        snapshot = self._snapshot_dir(seq)
        tmp = snapshot.with_name(snapshot.name + ".tmp")
        has_data = len(self.run.buffer) > 0  # TorchRL cannot dump an unwritten storage
        if has_data:
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.rmtree(snapshot, ignore_errors=True)
            self.run.buffer.dumps(tmp)  # ~2 ms: a copy into the page cache
        payload = {
            "updater": copy.deepcopy(self.run.updater.state_dict()),
            "teacher": self.teacher.state_dict(),
            "session": copy.deepcopy(self.state.__dict__),
            "buffer_snapshot": snapshot.name if has_data else None,
            "snapshot_seq": seq,
            "pending_steps": len(self._pending),
            # Mini-batch sampling draws from torch's global generator: a resumed
            # session samples as the uninterrupted one would have.
            "torch_rng": torch.get_rng_state(),
            "reason": reason,
            "saved_at": time.time(),
        }
        self._last_checkpoint = self._now()
        self.timings["checkpoint"].append(time.perf_counter() - start)

        def write() -> None:
            try:
                if has_data:
                    _fsync_tree(tmp)  # ~30 ms on this disk: off the main thread
                    os.replace(tmp, snapshot)  # the snapshot exists whole or not at all
                # Only now may the checkpoint name the snapshot.
                save_checkpoint(self.checkpoint_path, payload, self.meta)
                self._remove_old_snapshots(keep=snapshot.name)
            except BaseException as err:  # reported by the next save
                self._checkpoint_error = err

        if wait:
            write()
        else:
            self._checkpoint_thread = threading.Thread(target=write, name="checkpoint")
            self._checkpoint_thread.start()
        if wait:
            self._join_checkpoint()
        return self.checkpoint_path

    def _join_checkpoint(self) -> None:
        if self._checkpoint_thread is not None:
            self._checkpoint_thread.join()
            self._checkpoint_thread = None
        if self._checkpoint_error is not None:
            err, self._checkpoint_error = self._checkpoint_error, None
            raise RuntimeError(f"writing the checkpoint failed: {err}") from err

    def _remove_old_snapshots(self, keep: str) -> None:
        root = self.run_dir / BUFFER_DIR
        for path in root.glob(f"{SNAPSHOT_PREFIX}*"):
            if path.name != keep:
                shutil.rmtree(path, ignore_errors=True)

    def restore(self) -> dict[str, Any]:
        """Continues from ``run_dir``'s checkpoint: networks, optimizers, counters, buffer.

        Raises :class:`~torchrl_coach.runs.checkpoint.CheckpointError` on a damaged
        file or one made with another configuration (task, method, dimensions).
        """
        try:
            payload, _ = load_checkpoint(self.checkpoint_path, self.meta)
        except CheckpointError as err:
            raise CheckpointError(
                f"cannot resume from {self.run_dir}: {err} Start it with the configuration "
                f"of that session (see {self.run_dir / 'config.yaml'})."
            ) from err
        name = payload["buffer_snapshot"]
        snapshot = self.run_dir / BUFFER_DIR / (name or "none")
        if name is not None and not (snapshot / "buffer_metadata.json").is_file():
            raise CheckpointError(f"{self.checkpoint_path} names a missing buffer {snapshot}.")
        if name is not None:
            check_buffer_snapshot(snapshot)  # TorchRL's loads would unpickle what it holds
        try:
            self.run.updater.load_state_dict(payload["updater"])
            if name is not None:
                self.run.buffer.loads(snapshot)
        except (ValueError, RuntimeError, KeyError) as err:
            raise CheckpointError(f"{self.checkpoint_path} does not fit this run: {err}") from err
        if (
            len(self.run.buffer) != self.run.updater.counts["corrections"]
            and len(self.run.buffer) < self.run.buffer.storage.max_size
        ):
            raise CheckpointError(
                f"{snapshot} holds {len(self.run.buffer)} corrections, the checkpoint counts "
                f"{self.run.updater.counts['corrections']}."
            )
        self.teacher.load_state_dict(payload["teacher"])
        torch.set_rng_state(payload["torch_rng"])
        self.state = SessionState(**payload["session"])
        self.state.resumes += 1
        self._snapshot_seq = int(payload["snapshot_seq"])
        # A snapshot a killed process left half-made (".tmp") or unreferenced goes, and so
        # do the live storages of earlier processes (the snapshot holds their data).
        live = Path(self.run.buffer.storage.scratch_dir or "").name
        for pattern in (f"{SNAPSHOT_PREFIX}*", f"{LIVE_PREFIX}*"):
            for path in (self.run_dir / BUFFER_DIR).glob(pattern):
                if path.name not in (snapshot.name, live):
                    shutil.rmtree(path, ignore_errors=True)
        return payload


def _fsync_tree(root: Path) -> None:
    """Flushes every file of a freshly dumped buffer to disk (a crash keeps it whole)."""
    for path in root.rglob("*"):
        if path.is_file():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
