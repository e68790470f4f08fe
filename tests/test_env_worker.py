"""The env worker of overlap=true (and its in-process twin, the recipe's default): same steps
as the env itself, clear errors when it fails."""

import functools
import multiprocessing
import os
import signal
import sys
import threading
import time

import pytest
import torch
from children import child_outlives_killed_parent

from torchrl_coach.envs import make_env
from torchrl_coach.envs.env_worker import (
    EnvWorker,
    LocalEnvStepper,
    stop_child,
    worker_start_method,
)

FACTORY = functools.partial(make_env, "plate-slide", seed=3, observation="relative")


def _broken_factory():
    raise OSError("no such simulator")


@pytest.fixture(scope="module")
def worker():
    with EnvWorker(FACTORY, FACTORY().fake_tensordict()) as w:
        yield w


@pytest.fixture(scope="module")
def spawned_worker():
    with EnvWorker(FACTORY, FACTORY().fake_tensordict(), start_method="spawn") as w:
        yield w


@pytest.fixture(scope="module")
def local_stepper():
    stepper = LocalEnvStepper(FACTORY(), FACTORY().fake_tensordict())
    yield stepper
    stepper.close()


@pytest.mark.parametrize("which", ["worker", "spawned_worker", "local_stepper"])
def test_worker_steps_like_the_env(which, request):
    worker = request.getfixturevalue(which)
    env = FACTORY()
    root, local = worker.reset(), env.reset()
    assert torch.equal(root["state"], local["state"])
    generator = torch.Generator().manual_seed(0)
    dones = 0
    for _ in range(520):  # past the 500-step limit: one reset inside the worker
        action = torch.rand(4, generator=generator) * 2 - 1
        worker.send_step(action)
        step_next, root = worker.recv_step()
        local["action"] = action
        step, local = env.step_and_maybe_reset(local)
        for key in ("observation", "state", "reward", "done", "success"):
            assert torch.equal(step_next[key], step["next", key]), key
        assert torch.equal(root["state"], local["state"])
        dones += int(step_next["done"])
    assert dones >= 1


@pytest.mark.parametrize("which", ["worker", "local_stepper"])
def test_a_refused_step_is_reported_and_the_worker_goes_on(which, request):
    worker = request.getfixturevalue(which)
    worker.reset()
    worker.send_step(torch.tensor([0.0, float("nan"), 0.0, 0.0]))
    with pytest.raises(ValueError, match="not finite"):
        worker.recv_step()
    worker.send_step(torch.zeros(4))
    step_next, _ = worker.recv_step()
    assert step_next["observation"].isfinite().all()


def test_a_failing_env_factory_is_reported():
    with pytest.raises(RuntimeError, match="could not make its env(.|\n)*no such simulator"):
        EnvWorker(_broken_factory, FACTORY().fake_tensordict())


def test_a_dead_worker_is_reported_not_waited_for():
    w = EnvWorker(FACTORY, FACTORY().fake_tensordict())
    w.reset()
    os.kill(w.process.pid, signal.SIGKILL)
    w.process.join(10)
    with pytest.raises(RuntimeError, match="died"):
        w.send_step(torch.zeros(4))
        w.recv_step()
    w.close()


@pytest.mark.parametrize("which", ["worker", "local_stepper"])
def test_a_steps_views_stay_valid_while_the_following_step_is_computed(which, request):
    # overlapped_steps reads s_{t+1} (the root recv_step returned) while the worker
    # computes step t + 1: that step must be written elsewhere.
    worker = request.getfixturevalue(which)
    worker.reset()
    worker.send_step(torch.full((4,), 0.5))
    step_next, root = worker.recv_step()
    kept_next, kept_root = step_next.clone(), root.clone()
    worker.send_step(torch.full((4,), -0.5))
    following_next, _ = worker.recv_step()
    assert (step_next == kept_next).all() and (root == kept_root).all()
    assert not torch.equal(following_next["state"], kept_next["state"])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks only on Linux")
def test_the_worker_is_forked_only_from_a_process_with_one_python_thread():
    assert worker_start_method() == "fork"  # pytest's process: one thread, no CUDA
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        # a lock the other thread might hold while forking would stay locked in the child
        assert worker_start_method() == "spawn"
        with EnvWorker(FACTORY, FACTORY().fake_tensordict()) as w:
            assert w.start_method == "spawn"
            assert torch.isfinite(w.reset()["observation"]).all()
    finally:
        release.set()
        other.join()


def test_other_platforms_spawn(monkeypatch):
    monkeypatch.setattr(sys, "platform", "darwin")
    assert worker_start_method() == "spawn"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks only on Linux")
def test_a_forked_worker_ends_on_sigterm_whatever_the_parent_handles():
    # a run's StopRequest handles SIGTERM by setting a flag; the forked worker must not
    # inherit that, or terminate() would leave it running
    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        w = EnvWorker(FACTORY, FACTORY().fake_tensordict())
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert w.start_method == "fork"
    w.process.terminate()
    w.process.join(10)
    assert w.process.exitcode == -signal.SIGTERM
    w.close()


_KEPT: list = []  # the worker of the process the test kills, kept (not closed) until then


def _start_worker() -> int:
    factory = functools.partial(make_env, "plate-slide", seed=0)
    _KEPT.append(EnvWorker(factory, factory().fake_tensordict(), start_method="fork"))
    return _KEPT[-1].process.pid


def test_the_worker_ends_when_its_parent_is_killed():
    # A forked child holds a copy of its parent's end of the pipe (no end of file when the
    # parent dies, e.g. SIGKILL or out of memory): it must notice and end, not wait forever.
    assert not child_outlives_killed_parent(_start_worker)


def _deaf_child(conn, ignore_sigterm: bool) -> None:
    # Reads nothing from conn: a child stuck in its work never sees the stop command.
    if ignore_sigterm:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    conn.send_bytes(b"ready")
    while True:
        time.sleep(0.05)


@pytest.mark.parametrize("ignore_sigterm", [False, True])
def test_stop_child_ends_and_reaps_a_child_that_does_not_stop(ignore_sigterm):
    # A child that neither obeys its stop command nor (second case) SIGTERM is still gone,
    # and reaped, when stop_child returns: nothing outlives close().
    ctx = multiprocessing.get_context("fork")
    here, there = ctx.Pipe()
    process = ctx.Process(target=_deaf_child, args=(there, ignore_sigterm), daemon=True)
    process.start()
    try:
        assert here.poll(30) and here.recv_bytes() == b"ready"
        stop_child(process, here, b"stop", answered=True, timeout=0.2)
        assert not process.is_alive()
        assert process.exitcode == (-signal.SIGKILL if ignore_sigterm else -signal.SIGTERM)
    finally:  # where stop_child failed: no child left to hang this process' exit
        if process.is_alive():
            process.kill()
            process.join()
