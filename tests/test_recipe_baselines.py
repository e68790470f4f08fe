"""Short runs of the baselines, basic COACH (Algorithm 2) and DAgger (Algorithm 1), through
recipes/train.py on plate-slide."""

import math
import re
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from test_recipe import train

from torchrl_coach.envs import make_env
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.experiment import evaluate, load_policy, validate_config
from torchrl_coach.runs.tracking import read_scalars


def test_short_coach_run(tmp_path):
    train(tmp_path, "method=coach", "total_steps=600", "eval_interval=300", "eval_episodes=1")
    evals = read_scalars(tmp_path, prefix="eval/")
    assert list(evals) == [300, 600]
    for row in evals.values():
        assert all(math.isfinite(v) for v in row.values())
        assert row["buffer_size"] == 0  # Algorithm 2 keeps no corrections
        assert "loss_single_update" in row
        assert "loss_batch_update" not in row and "loss_human_model" not in row
    assert 0 < evals[300]["cumulative_corrections"] < evals[600]["cumulative_corrections"] <= 600
    policy, human_model, meta = load_policy(tmp_path)
    assert meta["method"] == "coach" and human_model is None
    assert 0.0 <= evaluate(policy, make_env("plate-slide", seed=5), 1)["success_rate"] <= 1.0


def test_short_dagger_run(tmp_path):
    train(
        tmp_path,
        "method=dagger",
        "total_steps=600",
        "dagger.steps_per_iteration=200",  # N = 3 iterations
        "eval_interval=150",
        "eval_episodes=1",
        "dagger.validation_episodes=1",
    )
    evals = read_scalars(tmp_path, prefix="eval/")
    assert list(evals) == [150, 300, 450, 600]
    # step 150 is in iteration 1 (steps 1-200), 300 and 450 in iterations 2 and 3; 600
    # ends iteration 3 and sees pi_hat_4
    assert [r["beta"] for r in evals.values()] == [1.0, 0.5, 0.25, 0.25]
    assert [r["learner_index"] for r in evals.values()] == [1, 2, 3, 4]
    assert [r["buffer_size"] for r in evals.values()] == [0, 200, 400, 600]
    for step, row in evals.items():
        # the teacher's effort: one label per visited state
        assert row["cumulative_corrections"] == row["cumulative_labels"] == step
        assert row["labels_per_step"] == 1.0 and row["feedback_rate"] == 100.0
        assert 0.0 <= row["success_rate"] <= 1.0
    assert evals[150]["expert_action_share"] == 1.0 and evals[150]["policy_updates"] == 0
    # 10, 20, 30 mini-batches of 20 (one epoch over 200, 400, 600 labels)
    assert evals[600]["policy_updates"] == 60
    iterations = read_scalars(tmp_path, prefix="dagger/")
    assert list(iterations) == [200, 400, 600]
    assert [r["dataset_size"] for r in iterations.values()] == [200, 400, 600]
    returned = read_scalars(tmp_path, prefix="returned/")[600]
    assert returned["iteration"] == iterations[600]["best_iteration"]
    assert 2 <= returned["iteration"] <= 4
    # models.pt holds the returned pi_hat, last_policy.pt the last one
    policy, human_model, meta = load_policy(tmp_path)
    assert meta["method"] == "dagger" and human_model is None
    last, _ = load_checkpoint(tmp_path / "last_policy.pt")
    same = all(torch.equal(v, last["policy"][k]) for k, v in policy.state_dict().items())
    assert same == (returned["iteration"] == 4)
    assert 0.0 <= evaluate(policy, make_env("plate-slide", seed=5), 1)["success_rate"] <= 1.0


@pytest.mark.parametrize(
    "override, message",
    [
        ("dagger.beta=1.5", "dagger.beta=1.5: p must lie in [0, 1]"),
        ("dagger.beta_schedule=linear", "dagger.beta_schedule='linear'"),
        ("dagger.steps_per_iteration=0", "dagger.steps_per_iteration=0"),
        ("dagger.steps_per_iteration=7000", "not a multiple of T=7000"),
        ("dagger.iterations=3", "dagger.iterations=3 x dagger.steps_per_iteration=5000"),
        ("dagger.epochs=0", "dagger.epochs=0"),
        ("num_seeds=2", "method=dagger trains one seed per process"),
        ("overlap=true", "method=dagger does not run with overlap=true"),
    ],
)
def test_bad_dagger_config_fails_before_training(override, message):
    # validate_config runs before any work in recipes/train.py; its command-line contract
    # (one short message, no traceback, nothing started) is test_recipe's.
    configs = Path(__file__).resolve().parents[1] / "configs"
    with initialize_config_dir(str(configs), version_base="1.3"):
        cfg = compose("train", overrides=["method=dagger", *override.split()])
    with pytest.raises(ValueError, match=re.escape(message)):
        validate_config(cfg)


@pytest.mark.parametrize("method", ["coach", "dagger"])
def test_baselines_are_refused_with_a_person_as_teacher(method):
    configs = Path(__file__).resolve().parents[1] / "configs"
    with initialize_config_dir(str(configs), version_base="1.3"):
        cfg = compose("teach", overrides=[f"method={method}"])
    with pytest.raises(ValueError, match=f"method={method} runs with the simulated teacher"):
        validate_config(cfg)
