"""The updates of step ``t`` on one core while the env computes step ``t`` on another.

In Algorithms 3 and 4 the updates made at step ``t`` read only ``s_t``, ``a_t``
and the teacher's ``h_t``; the environment's step ``t`` (which turns ``a_t``
into ``s_{t+1}``) reads only ``a_t``. Neither waits for the other, and the
policy that acts at ``t + 1`` needs both. So the two can run at the same time:

1. ``a_t = pi(s_t)`` in this process;
2. ``a_t`` goes to the env, which steps (and resets at the end of an
   episode) in a child process: :class:`EnvWorker`;
3. meanwhile the teacher judges ``(s_t, a_t)`` and the updater makes the
   updates of step ``t``;
4. ``s_{t+1}`` comes back, and step ``t + 1`` begins.

A simulated teacher's oracle reads only the state, so the worker can also
compute the oracle's action for ``s_{t+1}`` while the updates run, leaving
this process only the comparison with ``a_{t+1}`` (the oracles here are
stateless, so where they run changes nothing).

The result is the same computation as the collector-driven loop of
:func:`~torchrl_coach.runs.experiment.make_collector` (same updates, same order,
same random streams), bit for bit; only the wall time differs. It needs a
second free core: on a machine whose cores are all busy (for instance a grid
of several jobs per machine) it only adds the cost of the exchange.

TorchRL's ``AsyncEnvPool`` has this send/receive interface, but its round trip
costs more than overlapping could save: with one env of this kind,
``benchmarks/bench_env_worker.py`` measured 1.5-2.1 ms per step through the
pool's shared-memory exchange, against 0.5-0.6 ms for the step itself and
0.8-1.3 ms through :class:`EnvWorker`, which exchanges the step through two
shared-memory tensordicts (used in turn) and a pipe.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator
from typing import Any

import torch
import torch.multiprocessing as mp
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl._utils import timeit
from torchrl.envs import EnvBase

from torchrl_coach.modules.models import plain_network
from torchrl_coach.teachers.simulated import Oracle, SimulatedTeacher, Teacher

#: where the worker writes its oracle's action for the state it returns
EXPERT_ACTION_KEY = "expert_action"

_STEP, _RESET, _CLOSE = b"s", b"r", b"c"
_OK, _ERROR = b"k", b"e"


def worker_start_method() -> str:
    """``"fork"`` where forking this process is safe, else ``"spawn"``.

    A spawned worker imports torch, TorchRL and the simulator before it can make its env:
    about 4 s on a 2-core machine (``benchmarks/bench_env_worker.py``), paid by every
    ``overlap=true`` run before its first step.
    A forked one is a copy of this process, whose imports are done (PyTorch's ``DataLoader``
    forks its workers the same way on Linux, and resets torch's own thread pools in them).
    Forking copies only the calling thread, so a lock that another Python thread (a tracking
    client's, a progress bar's monitor) holds at that moment would stay locked in the child,
    and a forked child cannot use CUDA once this process has initialised it: fork only with
    one Python thread and no CUDA context, and only on Linux (macOS has fork, but its system
    libraries are not fork-safe, which is why Python spawns there by default).
    """
    if not sys.platform.startswith("linux"):
        return "spawn"
    if threading.active_count() > 1 or torch.cuda.is_initialized():
        return "spawn"
    return "fork"


def stop_child(process, conn, command: bytes, *, answered: bool, timeout: float = 10.0) -> None:
    """Asks a child process to end with ``command`` (and waits for its answer where it
    sends one), then joins it; terminates it if it is still running ``timeout`` s later,
    and kills it if it outlives that too. It has ended, and been reaped, on return."""
    try:
        if process.is_alive():
            conn.send_bytes(command)
            if answered and conn.poll(timeout):
                conn.recv_bytes()
    except (BrokenPipeError, EOFError, OSError):
        pass
    process.join(timeout=timeout)
    if process.is_alive():
        process.terminate()
        process.join(timeout=timeout)
    if process.is_alive():  # SIGTERM ignored or blocked
        process.kill()
        process.join()
    conn.close()


def await_answer(conn, process, name: str, what: str, timeout: float | None = None) -> bytes:
    """A child process' next message on ``conn``; raises ``RuntimeError`` where the child
    died, or did not answer within ``timeout`` seconds. Polls in 1 s slices: a child that
    died never answers."""
    waited = 0.0
    while not conn.poll(1.0):
        waited += 1.0
        if not process.is_alive():
            break
        if timeout is not None and waited >= timeout:
            raise RuntimeError(f"the {name} did not answer within {timeout} s ({what}).")
    try:
        return conn.recv_bytes()
    except EOFError:
        pass
    raise RuntimeError(
        f"the {name} (pid {process.pid}) died while {what} (exit code {process.exitcode})."
    )


def slot_views(slot: TensorDictBase) -> tuple[torch.Tensor, TensorDictBase, TensorDictBase]:
    """A slot's action, its ``"next"`` and the rest: views, so writes land in the slot."""
    return slot.get("action"), slot.get("next"), slot.exclude("action", "next")


def serve_command(
    env: EnvBase,
    root: TensorDictBase | None,
    views: tuple[torch.Tensor, TensorDictBase, TensorDictBase],
    oracle: Oracle | None,
    *,
    reset: bool,
) -> TensorDictBase:
    """What the worker does for one step (or reset) command; returns the env's new root.

    The step's ``"next"`` and the state that follows (with the oracle's action for it)
    are written into the slot whose :func:`slot_views` are ``views``.
    """
    action, shared_next, shared_root = views
    if reset:
        root = env.reset()
    else:
        root.set("action", action.clone())
        step, root = env.step_and_maybe_reset(root)
        shared_next.update_(step.get("next"))
    if oracle is not None:
        root.set(EXPERT_ACTION_KEY, oracle.action(root))
    shared_root.update_(root)
    return root


def _serve(
    conn,
    env_factory: Callable[[], EnvBase],
    slots: list[TensorDictBase],
    oracle: Oracle | None,
) -> None:
    """The child process: steps its env when asked, through the shared ``slots``."""
    torch.set_num_threads(1)
    # A forked child inherits the parent's handlers; a Python-level SIGTERM handler (a run's
    # StopRequest) would only set a flag in this copy, and terminate() would not end it.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # Ctrl-C reaches the whole process group: the parent finishes its step (with this
    # worker's answer), saves the run and closes the worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        env = env_factory()
    except Exception:  # the parent reports it; a bare crash would only say "EOF"
        conn.send_bytes(_ERROR + traceback.format_exc().encode())
        return
    conn.send_bytes(_OK)
    views = [slot_views(s) for s in slots]
    root = None
    parent = os.getppid()
    while True:
        # In slices: a forked child holds a copy of the parent's end of the pipe, so a
        # parent that was killed (SIGKILL, out of memory) leaves no end of file to read,
        # only a new parent process.
        if not conn.poll(1.0):
            if os.getppid() != parent:
                env.close()
                return
            continue
        try:
            message = conn.recv_bytes()
        except EOFError:
            message = _CLOSE
        command, slot = message[:1], message[1:2]
        try:
            if command == _CLOSE:
                env.close()
                with contextlib.suppress(OSError):  # a parent that is gone takes no answer
                    conn.send_bytes(_OK)
                return
            root = serve_command(env, root, views[slot[0]], oracle, reset=command == _RESET)
        except Exception as err:  # e.g. a non-finite action: the env refused the step
            conn.send_bytes(_ERROR + f"{type(err).__name__}: {err}".encode())
            continue
        conn.send_bytes(_OK)


def _copy(shared: TensorDictBase) -> TensorDict:
    # Out of shared memory into ordinary tensors. Built directly: TensorDict.clone of a
    # shared tensordict took several times longer for these ~7 flat entries.
    return TensorDict(
        {k: v.clone() for k, v in shared.items()}, shared.batch_size, device=shared.device
    )


class _Slots:
    """Two tensordicts shaped like one step, written in turn, and handed over as new
    tensordicts of their tensors (cheaper than ``exclude()``, which copies the structure
    with checks)."""

    def _make_slots(self, template: TensorDictBase, oracle: Oracle | None, shared: bool) -> None:
        template = template.clone()
        self.computes_oracle = oracle is not None
        if oracle is not None:
            template.set(EXPERT_ACTION_KEY, torch.zeros_like(template.get("action")))
        self.slots = [template.zero_(), template.clone()]
        if shared:
            self.slots = [slot.share_memory_() for slot in self.slots]
        self._slot = 0  # where the next step is written
        self._entries = [
            (dict(s.get("next").items()), dict(s.exclude("action", "next").items()))
            for s in self.slots
        ]

    def _hand_over(self) -> tuple[TensorDictBase, TensorDictBase]:
        next_entries, root_entries = self._entries[self._slot]
        slot = self.slots[self._slot]
        self._slot = 1 - self._slot
        shape, device = slot.batch_size, slot.device
        return (
            TensorDict(dict(next_entries), batch_size=shape, device=device),
            TensorDict(dict(root_entries), batch_size=shape, device=device),
        )


class EnvWorker(_Slots):
    """An env in a child process, stepped with :meth:`send_step` / :meth:`recv_step`.

    ``send_step`` hands the action over and returns at once; ``recv_step``
    waits for the step (the env resets itself when an episode ends, as a
    collector's ``step_and_maybe_reset`` does). Data goes through two
    shared-memory tensordicts shaped like ``template`` (an env's
    ``fake_tensordict()``), used in turn; commands through a pipe.

    ``recv_step`` returns views of shared memory, not copies: the worker
    writes the next step into the other tensordict, so a step's data stays
    valid while the following step is computed and is overwritten by the one
    after (as a collector with ``return_same_td=True`` overwrites its batch).
    Clone what must be kept longer.

    Args:
        env_factory: makes the env in the child; picklable where the child is
            spawned (see ``start_method``).
        template: the layout of one step, with ``"action"`` and ``"next"``.
        oracle: a stateless oracle (picklable) whose action for each state
            the worker returns is computed in the child and written at
            :data:`EXPERT_ACTION_KEY` of that state.
        timeout: seconds to wait for the child to start.
        start_method: how the child starts: ``"fork"`` (a copy of this process, ready in
            milliseconds), ``"spawn"`` (a fresh interpreter that imports torch, TorchRL and
            the simulator again: seconds) or ``None``, the default: ``"fork"`` where it is
            safe (see :func:`worker_start_method`), else ``"spawn"``.

    Raises:
        RuntimeError: the child died or failed to make its env.
        ValueError: the env refused a step (e.g. a non-finite action); the
            step was not taken and the worker stays usable.
    """

    def __init__(
        self,
        env_factory: Callable[[], EnvBase],
        template: TensorDictBase,
        *,
        oracle: Oracle | None = None,
        timeout: float = 120.0,
        start_method: str | None = None,
    ) -> None:
        self._make_slots(template, oracle, shared=True)
        self.start_method = start_method or worker_start_method()
        ctx = mp.get_context(self.start_method)
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_serve, args=(child, env_factory, self.slots, oracle), daemon=True
        )
        self.process.start()
        child.close()
        self._closed = False
        try:
            self._wait(timeout, "starting the env")
        except ValueError as err:  # the child sent the factory's traceback
            self.close()
            raise RuntimeError(f"the env worker could not make its env:\n{err}") from None

    def _wait(self, timeout: float | None, what: str) -> None:
        answer = await_answer(self._conn, self.process, "env worker", what, timeout)
        if answer[:1] == _ERROR:
            raise ValueError(answer[1:].decode())

    def _send(self, command: bytes, what: str) -> None:
        try:
            self._conn.send_bytes(command)
        except (BrokenPipeError, ConnectionResetError):
            self._closed = True
            raise RuntimeError(
                f"the env worker (pid {self.process.pid}) died before {what} "
                f"(exit code {self.process.exitcode})."
            ) from None

    def reset(self) -> TensorDictBase:
        """Resets the env; returns (a copy of) its first step."""
        self._send(_RESET + bytes([self._slot]), "resetting")
        self._wait(None, "resetting")
        return _copy(self.slots[self._slot].exclude("action", "next"))

    def send_step(self, action: torch.Tensor) -> None:
        """Starts the env's step with ``action``; returns without waiting."""
        self.slots[self._slot].get("action").copy_(action)
        self._send(_STEP + bytes([self._slot]), "stepping")

    def recv_step(self) -> tuple[TensorDictBase, TensorDictBase]:
        """Waits for the step: ``(next, root)``, the step's ``"next"`` entries and
        the tensordict the following step starts from (after a reset if it ended
        an episode); views of shared memory, valid until the step after next."""
        self._wait(None, "stepping")
        return self._hand_over()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        stop_child(self.process, self._conn, _CLOSE, answered=True)

    def __enter__(self) -> EnvWorker:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


class LocalEnvStepper(_Slots):
    """:class:`EnvWorker`'s interface with the env in this process, for one core.

    The same step as the worker's (:func:`serve_command`: ``step_and_maybe_reset``, the
    oracle's action for the state that follows) into the same two slots used in turn, so
    :func:`overlapped_steps` makes the same steps and updates with either; here the step
    runs in :meth:`recv_step`, after the step's updates, instead of beside them (the
    updates do not read the env, nor the env the updates). Against TorchRL's
    ``Collector(frames_per_batch=1)`` it saves that collector's per-step work for a batch of
    one step, 0.10-0.31 ms of a step (``benchmarks/bench_training_loop.py``, which times
    both; ``collector=torchrl`` runs the recipe on TorchRL's).

    Args:
        env: the env (without the teacher transform), stepped here; :meth:`close`
            closes it.
        template: the layout of one step, with ``"action"`` and ``"next"``.
        oracle: a stateless oracle whose action for each state is written at
            :data:`EXPERT_ACTION_KEY` of that state.
    """

    start_method = "in-process"

    def __init__(
        self, env: EnvBase, template: TensorDictBase, *, oracle: Oracle | None = None
    ) -> None:
        self.env, self._oracle = env, oracle
        self._make_slots(template, oracle, shared=False)
        self._views = [slot_views(s) for s in self.slots]
        self._root: TensorDictBase | None = None

    def reset(self) -> TensorDictBase:
        """Resets the env; returns (a copy of) its first step."""
        views = self._views[self._slot]
        self._root = serve_command(self.env, None, views, self._oracle, reset=True)
        return _copy(self.slots[self._slot].exclude("action", "next"))

    def send_step(self, action: torch.Tensor) -> None:
        """Keeps ``action`` for the step :meth:`recv_step` makes."""
        self.slots[self._slot].get("action").copy_(action)

    def recv_step(self) -> tuple[TensorDictBase, TensorDictBase]:
        """Makes the step: ``(next, root)`` as :meth:`EnvWorker.recv_step` returns them,
        valid until the step after next. Raises ``ValueError`` where the env refused the
        step (e.g. a non-finite action), which was then not taken."""
        views = self._views[self._slot]
        try:
            self._root = serve_command(self.env, self._root, views, self._oracle, reset=False)
        except Exception as err:
            raise ValueError(f"{type(err).__name__}: {err}") from err
        return self._hand_over()

    def close(self) -> None:
        self.env.close()


class _WorkerOracle(Oracle):
    """The oracle's action as the env worker computed it for this state."""

    def action(self, tensordict: TensorDictBase) -> torch.Tensor:
        return tensordict.get(EXPERT_ACTION_KEY)


def overlapped_steps(
    worker: EnvWorker,
    policy: TensorDictModule,
    teacher: Teacher,
    on_step: Callable[[TensorDictBase], Any],
    total_steps: int,
    *,
    feedback_key: str = "feedback",
) -> Iterator[tuple[TensorDictBase, Any]]:
    """``total_steps`` training steps with the env's step overlapping the updates.

    At each step: the policy acts, the teacher judges ``(s_t, a_t)``, the env
    starts its step, ``on_step(transition)`` makes the updates (the
    transition holds ``s_t``, ``a_t`` and ``("next", feedback_key)`` = ``h_t``,
    all an updater reads), then the env's step is collected. Yields
    ``(transition, on_step's result)`` with the whole ``"next"`` filled in,
    as the collector loop's transitions are.

    Where the worker computes the oracle's actions, a
    :class:`~torchrl_coach.teachers.simulated.SimulatedTeacher` reads them instead of
    asking its own oracle, for the duration of the loop.
    """
    oracle = None
    if worker.computes_oracle:
        if not isinstance(teacher, SimulatedTeacher):
            raise ValueError(
                f"the worker computes an oracle's actions, but the teacher is a "
                f"{type(teacher).__name__}, not a SimulatedTeacher that would read them."
            )
        oracle, teacher.oracle = teacher.oracle, _WorkerOracle()
    try:
        yield from _overlapped_steps(worker, policy, teacher, on_step, total_steps, feedback_key)
    finally:
        if oracle is not None:
            teacher.oracle = oracle


def _overlapped_steps(worker, policy, teacher, on_step, total_steps, feedback_key):
    # the policy's network on the observation tensor where it is a plain TensorDictModule
    network = plain_network(policy, ["observation"])
    root = worker.reset()
    teacher.reset()  # as TeacherTransform does at every reset
    for _ in range(int(total_steps)):
        with timeit("overlap/act"), torch.no_grad():
            if network is None:
                policy(root)
            else:
                root.set(policy.out_keys[0], network(root.get("observation")))
        # The env's step needs only a_t: it starts first, and the teacher judges
        # (s_t, a_t) while it runs (the worker writes the step beside s_t, not over it).
        worker.send_step(root.get("action"))
        try:
            with timeit("overlap/teacher"):
                h = teacher(root)
            if worker.computes_oracle:  # read; the collector's transitions do not have it
                del root[EXPERT_ACTION_KEY]
            root.set(("next", feedback_key), h)
            with timeit("overlap/updates"):
                info = on_step(root)
        except BaseException:
            # leave the worker idle, not mid-step, for whoever closes it; the error to report
            # is the teacher's or the update's, not one the step may raise as well
            with contextlib.suppress(Exception):
                worker.recv_step()
            raise
        # the time this process waits for the env: where it is large, the env is the
        # slower half of the step; where it is small, the updates are
        with timeit("overlap/wait_for_env"):
            step_next, following = worker.recv_step()
        root.get("next").update(step_next)
        if bool(step_next.get("done").any()):
            teacher.reset()
        yield root, info
        root = following
