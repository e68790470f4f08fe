"""Child processes of the library's workers, watched from a test."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable

import torch.multiprocessing as mp


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie has ended; init reaps it later)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _parent(start: Callable[[], int], pids) -> None:
    pids.put(start())  # the worker's child pid
    time.sleep(600)  # until killed


def child_outlives_killed_parent(start: Callable[[], int], timeout: float = 30.0) -> bool:
    """Forks a process that runs ``start`` (which starts a worker and returns its child's
    pid), kills that process with SIGKILL and says whether the worker's child is still
    running ``timeout`` seconds later."""
    ctx = mp.get_context("fork")
    pids = ctx.Queue()
    parent = ctx.Process(target=_parent, args=(start, pids))
    parent.start()
    try:
        child = pids.get(timeout=120)
        os.kill(parent.pid, signal.SIGKILL)
        parent.join(timeout=30)
        deadline = time.monotonic() + timeout
        while alive(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        outlived = alive(child)
        if outlived:
            os.kill(child, signal.SIGKILL)
        return outlived
    finally:
        if parent.is_alive():
            parent.kill()
