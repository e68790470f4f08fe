"""Running a recipe as a command, in a fork of the test process.

A fresh interpreter spends about 10 s of a 2-core machine importing torch, TorchRL,
TensorDict, Hydra and the simulator before a recipe does anything, and the suite starts a
recipe many times. :func:`run` keeps the command-line contract of ``subprocess.run`` (its own
process, its ``sys.argv``, environment, exit status, stdout and stderr) but forks this
process, whose imports are done, instead of starting an interpreter; the child runs the
script (or ``-m`` module) as ``__main__`` and exits. The same reasoning makes
``torch.utils.data.DataLoader`` fork its workers on Linux.

It forks only where that is safe and otherwise starts the command as ``subprocess.run``
would: where the env worker would not fork
(:func:`~torchrl_coach.envs.env_worker.worker_start_method`), a command with interpreter
options (``python -W ...``), a process with threads of a library's own (a GL rasterizer's,
an OpenMP pool's) or with a W&B client set up (a child would share its connection). Tests
that need a fresh interpreter (imports, warnings printed once, the environment a library
reads at import) call ``subprocess`` themselves.
"""

from __future__ import annotations

import io
import os
import runpy
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Mapping, Sequence
from pathlib import Path

from torchrl_coach.envs.env_worker import worker_start_method

# What the recipes import at their top: imported once in the test process, so that every
# forked child starts with them.
WARM_IMPORTS = (
    "hydra",
    "tqdm",
    "metaworld",
    "torchrl_coach.runs.experiment",
    "torchrl_coach.runs.many_seeds",
    "torchrl_coach.runs.tracking",
    "torchrl_coach.runs.grid",
    "torchrl_coach.runs.video",
)
# Environment variables a library reads once, at import: a command that sets them to other
# values than this process has needs its own interpreter.
READ_AT_IMPORT = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "SDL_VIDEODRIVER", "SDL_AUDIODRIVER")


def _target(cmd: Sequence[str]) -> tuple[str, str, list[str]] | None:
    """``("path", script, args)`` of ``[python, script.py, args...]``, ``("module", name,
    args)`` of ``[python, -m, name, args...]``; None for any other command."""
    if len(cmd) < 2 or cmd[0] != sys.executable:
        return None
    if cmd[1].endswith(".py"):
        return "path", cmd[1], list(cmd[2:])
    if cmd[1] == "-m" and len(cmd) > 2:
        return "module", cmd[2], list(cmd[3:])
    return None


def _native_threads() -> int:
    """Threads of this process that are not Python threads (-1 where it cannot tell)."""
    try:
        return len(os.listdir("/proc/self/task")) - threading.active_count()
    except OSError:
        return -1


# Threads already running when the tests start (none where conftest.py's one-thread OpenBLAS
# holds); any thread started later is a library's own.
_AT_IMPORT = _native_threads()


def no_library_threads_since_import() -> bool:
    """Whether no thread of a library's own started since this module's import.

    Forking copies only the calling thread. A library's own threads (Mesa's llvmpipe
    rasterizer once a GL context was made here, an OpenMP pool) are gone in the child while
    their state says they exist: a child that rendered after an in-process render waited
    forever.
    """
    now = _native_threads()
    return 0 <= now <= _AT_IMPORT


def can_fork(env: Mapping[str, str] | None = None) -> bool:
    # the env worker's rule first (Linux, one Python thread, no CUDA context), then what
    # only a test process runs into
    if worker_start_method() != "fork" or not no_library_threads_since_import():
        return False
    setup = sys.modules.get("wandb.sdk.wandb_setup")
    if setup is not None and getattr(setup, "_singleton", None) is not None:
        return False
    if env is not None and any(env.get(k) != os.environ.get(k) for k in READ_AT_IMPORT):
        return False
    return True


def _warm_up() -> None:
    import importlib

    for name in WARM_IMPORTS:
        importlib.import_module(name)


def _child(target: tuple[str, str, list[str]], env: Mapping[str, str] | None, out, err) -> None:
    """Runs in the forked child: never returns."""
    code = 1
    try:
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        sys.stdout = io.TextIOWrapper(os.fdopen(1, "wb", closefd=False), line_buffering=True)
        sys.stderr = io.TextIOWrapper(os.fdopen(2, "wb", closefd=False), line_buffering=True)
        sys.stdin = open(os.devnull)  # noqa: SIM115 (the child exits without closing it)
        # the signals a fresh interpreter starts with (pytest's may be installed here)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if env is not None:
            os.environ.clear()
            os.environ.update(env)
        # a fresh interpreter's logging: Hydra configures it from scratch
        import logging

        root = logging.getLogger()
        for handler in list(root.handlers):
            root.removeHandler(handler)
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()
        # exit handlers: the child's own, as a fresh interpreter runs them, not the ones it
        # inherited from this process (multiprocessing's, which ends the child's own
        # daemonic workers, registered again)
        import atexit
        import multiprocessing.util

        atexit._clear()
        atexit.register(multiprocessing.util._exit_function)
        kind, name, argv = target
        try:
            if kind == "path":  # as `python script.py`: the script's folder first on the path
                sys.argv = [name, *argv]
                sys.path.insert(0, str(Path(name).resolve().parent))
                runpy.run_path(name, run_name="__main__")
            else:  # as `python -m name`
                sys.argv = [name, *argv]
                runpy.run_module(name, run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exit_:
            if exit_.code is None:
                code = 0
            elif isinstance(exit_.code, int):
                code = exit_.code
            else:
                print(exit_.code, file=sys.stderr)
                code = 1
        except BaseException:
            traceback.print_exc()
            code = 1
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


def run(
    cmd: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    timeout: float = 600,
    check: bool = False,
    capture_output: bool = True,
    text: bool = True,
) -> subprocess.CompletedProcess:
    """``subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)``,
    a ``[sys.executable, script.py, ...]`` or ``[sys.executable, -m, module, ...]`` command
    run in a fork."""
    if not (capture_output and text):
        raise ValueError("forked.run captures the output as text; call subprocess for others.")
    cmd = [str(c) for c in cmd]
    target = _target(cmd)
    if target is not None:
        _warm_up()  # before the checks: an import that starts a thread must be seen by them
    if target is None or not can_fork(env):
        return subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            env=None if env is None else dict(env),
            timeout=timeout,
            check=check,
        )
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        pid = os.fork()
        if pid == 0:
            _child(target, env, out, err)
        deadline = time.monotonic() + timeout
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                raise subprocess.TimeoutExpired(cmd, timeout)
            time.sleep(0.02)
        returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        proc = subprocess.CompletedProcess(
            cmd,
            returncode,
            out.read().decode(errors="replace"),
            err.read().decode(errors="replace"),
        )
    if check:
        proc.check_returncode()
    return proc
