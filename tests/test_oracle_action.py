"""teacher.oracle_action: the thesis' teacher (raw) against the clipped and normalized oracles."""

from __future__ import annotations

import csv
import itertools
import math
import sys
from pathlib import Path

import forked
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from torchrl_coach.envs import make_env, make_oracle
from torchrl_coach.envs.kuka.oracles import STRATEGIES
from torchrl_coach.envs.oracle_action import ORACLE_ACTIONS, shape_oracle_action
from torchrl_coach.runs.experiment import TrainingSteps, build_run, validate_config
from torchrl_coach.teachers.simulated import SimulatedTeacher

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"

EPSILON = 0.1


def test_shapes_of_the_oracle_action():
    a = np.array([[2.0, -4.0, 0.5, 1.0], [0.25, -0.5, 1.0, 0.0]])
    assert shape_oracle_action(a, "raw") is a
    assert shape_oracle_action(a, "clipped").tolist() == [[1.0, -1.0, 0.5, 1.0], a[1].tolist()]
    # divided by 4 (exact in binary); a row within the bounds is left as it is
    assert shape_oracle_action(a, "normalized").tolist() == [
        [0.5, -1.0, 0.125, 0.25],
        a[1].tolist(),
    ]
    with pytest.raises(ValueError, match="raw.*clipped.*normalized"):
        shape_oracle_action(a, "clip")


def oracle_states(steps: int = 150) -> list[TensorDict]:
    """plate-slide states along the clipped oracle's own trajectory."""
    env = make_env("plate-slide", seed=0)
    oracle = make_oracle("plate-slide", oracle_action="clipped")
    td, states = env.reset(), []
    for _ in range(steps):
        states.append(td.clone())
        td["action"] = oracle.action(td)
        td = env.step(td)["next"]
        if bool(td["done"]):
            td = env.reset()
    return states


def test_raw_teacher_corrects_a_saturated_agent_where_the_clipped_one_is_silent():
    raw, clipped, normalized = (
        make_oracle("plate-slide", oracle_action=m) for m in ("raw", "clipped", "normalized")
    )
    teachers = {
        m: SimulatedTeacher(make_oracle("plate-slide", oracle_action=m), alpha=1.0, tau=0.0, seed=0)
        for m in ORACLE_ACTIONS
    }
    beyond = 0
    for td in oracle_states():
        command = raw.action(td)
        # the agent does what the clipped oracle does: saturated in the oracle's direction
        td["action"] = clipped.action(td)
        h = {m: teacher(td) for m, teacher in teachers.items()}
        assert torch.equal(h["clipped"], torch.zeros(4))
        over = command.abs() > 1.0 + EPSILON
        beyond += int(over.any())
        assert torch.equal(h["raw"] != 0, over)  # corrected exactly where the command is beyond
        assert torch.equal(h["raw"][over], torch.sign(command[over]))
        # the normalized oracle: in the bounds, in the command's direction
        scaled = normalized.action(td)
        assert float(scaled.abs().max()) <= 1.0
        largest = max(1.0, float(command.abs().max()))
        torch.testing.assert_close(scaled * largest, command, rtol=1e-6, atol=0.0)
    # Meta-World's plate-slide policy commands beyond the bounds on most of these steps
    assert beyond > 50
    assert teachers["raw"].corrected_steps == beyond and teachers["clipped"].corrected_steps == 0


def test_kuka_oracles_command_within_the_bounds():
    """With the default action scale the three settings compare the same action (to rounding)."""
    for task, strategy in itertools.product(("kuka-push-box", "kuka-park-box"), STRATEGIES):
        env = make_env(task, seed=0)
        oracles = {m: make_oracle(task, strategy=strategy, oracle_action=m) for m in ORACLE_ACTIONS}
        td = env.reset()
        for _ in range(100):
            a = {m: o.action(td) for m, o in oracles.items()}
            assert float(a["raw"].abs().max()) <= 1.0 + 1e-9
            for m in ("clipped", "normalized"):
                torch.testing.assert_close(a[m], a["raw"], rtol=0.0, atol=1e-6)
            td["action"] = a["raw"]
            td = env.step(td)["next"]


def test_an_unknown_oracle_action_is_refused_before_work_starts():
    with initialize_config_dir(str(CONFIGS), version_base="1.3"):
        cfg = compose("train", ["teacher.oracle_action=clip"])
    with pytest.raises(ValueError, match=r"teacher.oracle_action='clip'.*\['raw', 'clipped'"):
        validate_config(cfg)
    for task in ("plate-slide", "kuka-push-box"):
        with pytest.raises(ValueError, match="choose one of"):
            make_oracle(task, oracle_action="none")


def test_the_default_teacher_is_the_thesis_raw_oracle():
    with initialize_config_dir(str(CONFIGS), version_base="1.3"):
        for overrides in ([], ["+experiment=fig5_1"], ["+experiment=fig5_3"]):
            cfg = compose("train", overrides)
            assert cfg.teacher.oracle_action == "raw"
    assert build_run_teacher(cfg).oracle.oracle_action == "raw"


def build_run_teacher(cfg) -> SimulatedTeacher:
    cfg.num_seeds, cfg.total_steps = 1, 1
    return build_run(cfg).teacher


def recorded_training(oracle_action: str, steps: int) -> list[tuple[float, bool, bool]]:
    """A short D-COACH training on plate-slide; per step ``(P_h, agent off the oracle, corrected)``.

    "Off": beyond epsilon of the oracle's action (as the teacher compares it) on some dimension.
    """
    with initialize_config_dir(str(CONFIGS), version_base="1.3"):
        overrides = ["method=d_coach", f"teacher.oracle_action={oracle_action}", "progress=false"]
        cfg = compose("train", overrides)
    run = build_run(cfg)
    teacher, record = run.teacher, []
    judge = teacher._feedback

    def recording(td):
        p = teacher.probability()
        off = bool(((teacher.oracle.action(td) - td["action"]).abs() > teacher.epsilon).any())
        h = judge(td)
        record.append((p, off, bool(h.any())))
        return h

    teacher._feedback = recording
    loop = TrainingSteps(run, steps)
    try:
        for _ in loop:
            pass
    finally:
        loop.shutdown()
    return record


def test_feedback_rate_follows_p_h_under_the_raw_teacher():
    """A short plate-slide training: the raw teacher keeps correcting at the rate P_h.

    The teacher's draw at step t is its own Bernoulli(P_h(t)), independent of the trajectory so
    far, so the corrections C of n steps have mean sum(off_t P_h(t)) and variance
    sum(off_t P_h (1 - P_h)) given the steps where the agent is off the oracle (a martingale:
    the bound holds although the trajectory depends on earlier feedback). Bounds: 4.5 standard
    deviations (normal approximation: a correct teacher fails with a chance below 1e-5).
    Under the raw teacher the agent, saturated towards commands beyond the bounds, is off the
    oracle at almost every step, so C stays near sum P_h; under the clipped one it matches the
    oracle at many more steps (a two-proportion test with the same bound).
    """
    n, z = 3000, 4.5
    stats = {}
    for mode in ("raw", "clipped"):
        record = recorded_training(mode, n)
        assert len(record) == n
        corrected = sum(c for _, _, c in record)
        mean = sum(p for p, off, _ in record if off)
        var = sum(p * (1 - p) for p, off, _ in record if off)
        assert abs(corrected - mean) <= z * math.sqrt(var), (mode, corrected, mean, var)
        stats[mode] = (sum(not off for _, off, _ in record) / n, corrected)
    (on_raw, c_raw), (on_clipped, c_clipped) = stats["raw"], stats["clipped"]
    pooled = (on_raw + on_clipped) / 2
    assert on_clipped - on_raw > z * math.sqrt(2 * pooled * (1 - pooled) / n), stats
    # and so the raw teacher gives more feedback, near sum P_h (printed with -s)
    p_sum = sum(p for p, _, _ in record)
    print(
        f"sum P_h {p_sum:.0f}; corrections raw {c_raw}, clipped {c_clipped}; on the oracle "
        f"at {on_raw:.1%} (raw) / {on_clipped:.1%} (clipped) of the steps"
    )
    assert c_raw > c_clipped


def test_a_run_saved_before_the_setting_resumes_with_the_clipped_oracle(tmp_path):
    def train(run_dir, *overrides):
        cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"hydra.run.dir={run_dir}"]
        proc = forked.run(
            [*cmd, "progress=false", "method=d_coach", *overrides],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc.stdout + proc.stderr

    run_dir = tmp_path / "run"
    assert "teacher.oracle_action=raw" in train(run_dir, "total_steps=200", "eval_interval=100")
    config = run_dir / "config.yaml"
    old = config.read_text().replace("  oracle_action: raw\n", "")  # as such runs saved it
    assert "oracle_action" not in old
    config.write_text(old)
    log = train(tmp_path / "hydra", f"resume={run_dir}", "total_steps=300")
    assert "teacher.oracle_action=clipped" in log


def test_plot_keeps_the_teachers_apart(tmp_path):
    from test_plot import fake_run

    fake_run(tmp_path / "runs" / "raw", "bd_coach", [0.2, 0.6])
    fake_run(tmp_path / "runs" / "old", "bd_coach", [0.0, 0.4])
    config = tmp_path / "runs" / "old" / "config.yaml"  # saved before the setting existed
    config.write_text(config.read_text().replace("  oracle_action: raw\n", ""))
    plot = [sys.executable, str(ROOT / "recipes" / "plot.py"), str(tmp_path / "runs")]
    out = tmp_path / "fig" / "x"
    for select, conditions in (
        ([], {"raw", "clipped"}),
        (["--select", "teacher.oracle_action=clipped"], {"clipped"}),
    ):
        proc = forked.run(
            [*plot, "--out", str(out), *select], capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        with (tmp_path / "fig" / "x_final.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert {r["condition"] for r in rows} == {
            f"e=0.1, K=15000, relative, {c} oracle" for c in conditions
        }
        assert all(r["seeds"] == "1" for r in rows)
