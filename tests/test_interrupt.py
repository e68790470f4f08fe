"""Ctrl-C and SIGTERM during recipes/train.py: the run is saved at the step reached."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from torchrl_coach.runs.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
# Short episodes (their logs show that training is under way) and no evaluation before
# the interrupt, so a checkpoint can only come from the interrupt itself.
RUN = ["method=d_coach", "env.max_episode_steps=20", "eval_episodes=1", "progress=false"]


def train_cmd(run_dir: Path) -> list[str]:
    return [sys.executable, str(ROOT / "recipes" / "train.py"), f"hydra.run.dir={run_dir}", *RUN]


def wait_for_episode_logs(run_dir: Path, proc: subprocess.Popen, timeout: float = 300) -> None:
    # How long the build takes depends on the machine's load: wait for a sign of training.
    deadline = time.monotonic() + timeout
    while not any(p.stat().st_size for p in run_dir.glob("**/episode/*.csv")):
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "training did not start in time"
        time.sleep(0.2)


@pytest.mark.parametrize(
    "num_seeds, signum", [(1, signal.SIGINT), (2, signal.SIGTERM)], ids=["one_seed", "two_seeds"]
)
def test_interrupt_saves_the_step_reached_and_resume_goes_on(tmp_path, num_seeds, signum):
    run_dir = tmp_path / "run"
    cmd = train_cmd(run_dir) + [
        f"num_seeds={num_seeds}",
        "total_steps=100000",
        "eval_interval=100000",
    ]
    env = {**os.environ, "WANDB_MODE": "offline"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        wait_for_episode_logs(run_dir, proc)
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    last = stderr.strip().splitlines()[-1]
    name = signal.Signals(signum).name
    found = re.fullmatch(
        rf"{name} at step (\d+): run state saved in (.+); "
        r"resume with python recipes/train\.py resume=(.+)",
        last,
    )
    assert found and found.group(2) == found.group(3) == str(run_dir), last
    step = int(found.group(1))
    assert 20 <= step < 100000  # past the first episode, long before the end

    payload, _ = load_checkpoint(run_dir / "checkpoint.pt")
    if num_seeds == 1:
        assert payload["counters"]["step"] == step
    else:
        assert payload["step"] == step
    assert payload["updater"]["t"] == step and payload["teacher"]["t"] == step

    # Resume: it goes on from that step to 30 steps later (the last step evaluates).
    resumed = subprocess.run(
        train_cmd(tmp_path / "hydra") + [f"resume={run_dir}", f"total_steps={step + 30}"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    payload, _ = load_checkpoint(run_dir / "checkpoint.pt")
    assert payload["updater"]["t"] == step + 30 and payload["teacher"]["t"] == step + 30
