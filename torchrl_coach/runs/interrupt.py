"""Ctrl-C and SIGTERM during training: finish the step, save the run, say how to resume.

Python's default Ctrl-C raises ``KeyboardInterrupt`` wherever the main thread
is, possibly halfway through an update (the policy stepped, its optimizer not)
or a buffer write, and the run's checkpoint is then the last evaluation's. The
training loops install :class:`StopRequest` instead: the first SIGINT or
SIGTERM only asks for a stop, the loop ends the step it is in, saves the whole
run state at that step and :meth:`StopRequest.exit` prints one line saying how
to resume. A second Ctrl-C raises ``KeyboardInterrupt`` at once (the
checkpoint on disk is then the previous one, never a half-written file).
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """SIGINT / SIGTERM handlers that record the request; :meth:`restore` puts back
    the previous handlers. Install it in the main thread."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {s: signal.signal(s, self._handle) for s in SIGNALS}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now
        self.signum = signum

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)

    def exit(self, run_dir: str | Path, step: int, *, saved: bool) -> None:
        """Prints where the run stopped and how to resume; exits with ``128 + signal``."""
        assert self.signum is not None
        name = signal.Signals(self.signum).name
        if saved:
            line = f"{name} at step {step}: run state saved in {run_dir}; resume with {resume_command(run_dir)}"
        else:
            line = f"{name} at step {step}: nothing saved (checkpoint=false)"
        print(line, file=sys.stderr, flush=True)
        raise SystemExit(128 + self.signum)


def resume_command(run_dir: str | Path) -> str:
    return f"python recipes/train.py resume={run_dir}"
