"""How the recipes end on bad input: one ``error: ...`` block and a non-zero exit.

Hydra prints the stack of any exception a task raises, which buries the one
line a user needs (the setting and what is allowed). :func:`report_errors`
turns the errors that mean "this input cannot be used" (a bad value, a missing
or refused file, a config key that does not exist) into that line; a bug
(any other exception) keeps its traceback. ``HYDRA_FULL_ERROR=1`` shows the
full stack for the input errors too, as Hydra's own errors do.
"""

from __future__ import annotations

import functools
import os
import signal
import sys
from collections.abc import Callable
from typing import Any, TypeVar

from omegaconf.errors import OmegaConfBaseException

#: Exit status of a run refused for its input (argparse uses 2 for bad arguments too).
INPUT_ERROR = 2

#: What bad input raises here: ``ValueError`` (CheckpointError included) from the
#: checks, ``OSError`` for missing or unreadable files, OmegaConf's errors for keys
#: that do not exist or values of the wrong type.
INPUT_ERRORS: tuple[type[BaseException], ...] = (ValueError, OSError, OmegaConfBaseException)

F = TypeVar("F", bound=Callable[..., Any])


def full_errors() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR") == "1"


def fail(message: str, status: int = INPUT_ERROR) -> None:
    """Prints ``error: message`` to stderr and exits with ``status``."""
    print(f"error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(status)


def report_errors(main: F) -> F:
    """``main``, ending in :func:`fail` on an input error (see the module's docstring).

    Put it under ``@hydra.main`` (Hydra then never sees the exception) or on an
    argparse ``main``.
    """

    @functools.wraps(main)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return main(*args, **kwargs)
        except INPUT_ERRORS as err:
            if full_errors():
                raise
            fail(str(err).strip() or type(err).__name__)
        except KeyboardInterrupt:  # before a loop took over Ctrl-C, or a second Ctrl-C
            if full_errors():
                raise
            fail("interrupted.", 128 + signal.SIGINT)

    return wrapper  # type: ignore[return-value]
