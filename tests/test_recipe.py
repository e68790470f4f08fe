"""End-to-end runs of recipes/train.py, as a user types them."""

import math
import os
import re
import sys
from pathlib import Path

import forked
import pytest
import torch

from torchrl_coach.envs import make_env
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.cli import INPUT_ERROR
from torchrl_coach.runs.experiment import evaluate, load_policy
from torchrl_coach.runs.tracking import read_scalars

ROOT = Path(__file__).resolve().parents[1]
EVAL_COLUMNS = {
    "step",
    "episode",
    "success_rate",
    "feedback_rate",
    "cumulative_corrections",
    "buffer_size",
    "loss_single_update",
    "loss_batch_update",
}


def train(tmp_path, *overrides, check=True):
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    env.pop("WANDB_API_KEY", None)
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        f"hydra.run.dir={tmp_path}",
        "progress=false",
        *overrides,
    ]
    proc = forked.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.mark.parametrize("method", ["bd_coach", "d_coach"])
def test_short_run_logs_and_saves(tmp_path, method):
    # episodes of 200 steps, so that some end within the run
    short = ("total_steps=600", "eval_interval=300", "eval_episodes=2", "env.max_episode_steps=200")
    train(tmp_path, f"method={method}", *short)
    evals = read_scalars(tmp_path, prefix="eval/")
    assert list(evals) == [300, 600]
    columns = EVAL_COLUMNS | ({"loss_human_model"} if method == "bd_coach" else set())
    for row in evals.values():
        assert columns <= set(row), columns - set(row)
        assert all(math.isfinite(v) for v in row.values())
        assert 0.0 <= row["success_rate"] <= 1.0
    last = evals[600]
    assert 0 < last["cumulative_corrections"] <= 600
    assert last["buffer_size"] == min(last["cumulative_corrections"], 15000)
    episodes = read_scalars(tmp_path, prefix="episode/")
    assert episodes and all(0 <= r["feedback_rate"] <= 100 for r in episodes.values())
    # the saved policy loads and runs again
    policy, human_model, meta = load_policy(tmp_path)
    assert meta["task"] == "plate-slide" and meta["method"] == method
    assert (human_model is not None) == (method == "bd_coach")
    result = evaluate(policy, make_env("plate-slide", seed=5), episodes=1)
    assert 0.0 <= result["success_rate"] <= 1.0
    assert (tmp_path / "checkpoint.pt").is_file()
    proc = forked.run(
        [sys.executable, str(ROOT / "recipes" / "evaluate.py"), str(tmp_path), "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert '"success_rate"' in proc.stdout


def test_wandb_offline_run(tmp_path):
    train(tmp_path, "logger=wandb", "total_steps=300", "eval_interval=150", "eval_episodes=1")
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1, list(tmp_path.rglob("*"))[:20]
    files = list(runs[0].glob("*.wandb"))
    assert files and files[0].stat().st_size > 0
    history = files[0].read_bytes()
    assert b"eval/success_rate" in history and b"eval/feedback_rate" in history


def test_bad_config_fails_before_training(tmp_path):
    # The command line's contract for a user's mistake; which settings are checked, and the
    # message each gets, is test_each_train_setting_is_checked (in this process).
    proc = train(tmp_path, "error_magnitude=0", "teacher.tau=-1", check=False)
    assert proc.returncode == INPUT_ERROR
    assert "e must be > 0" in proc.stderr and "teacher.tau" in proc.stderr, proc.stderr[-2000:]
    # one short block: the message, no stack (HYDRA_FULL_ERROR=1 shows it)
    assert proc.stderr.startswith("error: invalid configuration:"), proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) <= 5
    assert not (tmp_path / "logs").exists()  # nothing was started


def test_the_stack_is_shown_with_hydra_full_error(tmp_path):
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"hydra.run.dir={tmp_path}"]
    proc = forked.run([*cmd, "seed=abc"], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode != 0 and "Traceback" in proc.stderr and "seed='abc'" in proc.stderr


# Every setting of configs/train.yaml and configs/teach.yaml that has a range, with a value
# outside it: refused by validate_config (train) or validate_teach_config (teach), naming it.
TRAIN_SETTINGS = [
    ("env=plate_slide env.name=plate-slide-side", "unknown task"),
    ("method.name=tamer", "unknown method"),
    ("error_magnitude=0", "e must be > 0"),
    ("error_magnitude=-0.1", "e must be > 0"),
    ("buffer_size=10", "buffer_size=10"),
    ("teacher.alpha=1.5", "teacher.alpha"),
    ("teacher.tau=-1", "teacher.tau"),
    ("observation=pixels", "observation"),
    ("overlap=sometimes", "overlap='sometimes'"),
    ("collector=ray", "collector='ray'"),
    ("overlap=true num_seeds=2 batched_env=parallel", "overlap=true steps the envs in one"),
    ("seed=abc", "seed='abc'"),
    ("seed=-1", "seed=-1"),
    ("num_threads=0", "num_threads=0"),
    ("update_threads=0", "update_threads=0: must be an integer >= 1"),
    ("update_threads=two", "update_threads='two'"),
    ("envs_in_process=-1", "envs_in_process=-1: must be an integer >= 0"),
    ("num_seeds=4 envs_in_process=4", "envs_in_process=4: must be < num_seeds=4"),
    ("error_magnitude=[0.1,0.2,0.3]", "3 values for 4 action dimensions"),
    ("env=kuka_push_box error_magnitude=[0.5,0.5,0.5,0.5]", "4 values for 2 action dimensions"),
    ("env=kuka_park_box env.strategy=smoth", "env.strategy='smoth': choose one of"),
    ("+env.strategy=smooth", "env.strategy='smooth': a Meta-World task has one scripted"),
    ("error_magnitude=abc", "error_magnitude='abc'"),
    ("error_magnitude=[]", "error_magnitude=[]"),
    ("batch_size=0", "batch_size=0"),
    ("batch_size=abc", "batch_size='abc'"),
    ("buffer_sampling_rate=0", "buffer_sampling_rate=0"),
    ("policy_lr=0", "policy_lr=0"),
    ("human_model_lr=abc", "human_model_lr='abc'"),
    ("policy_cells=[0]", "policy_cells=[0]"),
    ("human_model_cells=512", "human_model_cells=512"),
    ("human_model_feedback=round", "human_model_feedback='round'"),
    ("teacher.alpha=abc", "teacher.alpha='abc'"),
    ("teacher.epsilon=-0.1", "teacher.epsilon=-0.1"),
    ("total_steps=1e5", "total_steps=100000.0"),
    ("eval_interval=0", "eval_interval=0"),
    ("eval_episodes=0", "eval_episodes=0"),
    ("num_seeds=abc", "num_seeds='abc'"),
    ("batched_env=threads", "batched_env='threads'"),
    ("progress=maybe", "progress='maybe'"),
    ("checkpoint=1", "checkpoint=1"),
    ("env.max_episode_steps=0", "env.max_episode_steps=0"),
    ("video.fps=0", "video.fps=0"),
]


@pytest.mark.parametrize("override, message", TRAIN_SETTINGS)
def test_each_train_setting_is_checked(override, message):
    from hydra import compose, initialize_config_dir

    from torchrl_coach.runs.experiment import validate_config
    from torchrl_coach.runs.video import check_video_config

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=override.split())
    with pytest.raises(ValueError, match=re.escape(message)):
        validate_config(cfg)
        check_video_config(cfg)


AUTO_OVERLAP = [  # overrides, overlap=auto's answer on 2 cores
    ("", True),
    ("method=d_coach num_seeds=4", True),
    ("num_seeds=4 batched_env=serial", True),
    ("num_seeds=4 batched_env=parallel", False),  # the envs are in processes of their own
    ("collector=torchrl", False),  # TorchRL's Collector, asked for by name
    ("method=hg_dagger", False),
    ("method=dagger", False),
    ("env=kuka_push_box teacher=person", False),
    ("env=kuka_push_box", True),
    ("overlap=false", False),
    ("total_steps=4999", False),  # too short to win back a child's start
]


@pytest.mark.parametrize("override, expected", AUTO_OVERLAP)
def test_auto_makes_children_where_a_second_core_and_the_run_allow(monkeypatch, override, expected):
    from hydra import compose, initialize_config_dir

    from torchrl_coach.runs import workers
    from torchrl_coach.runs.experiment import config_problems

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=override.split())
    assert config_problems(cfg) == []
    monkeypatch.setattr(workers, "available_cores", lambda: 2)
    assert workers.resolve_overlap(cfg) is expected
    # the evaluations: in a child wherever it pays, whatever the method or collector
    assert workers.resolve_eval_worker(cfg) is (override != "total_steps=4999")
    monkeypatch.setattr(workers, "available_cores", lambda: 1)  # e.g. a 1-CPU SLURM task
    assert workers.resolve_overlap(cfg) is (override == "overlap=true")
    assert workers.resolve_eval_worker(cfg) is False


def test_evaluate_on_a_folder_without_models(tmp_path):
    (tmp_path / "config.yaml").write_text("seed: 0\n")
    cmd = [sys.executable, str(ROOT / "recipes" / "evaluate.py"), str(tmp_path)]
    proc = forked.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == INPUT_ERROR and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == f"error: no checkpoint at {tmp_path / 'models.pt'}."
    proc = forked.run([*cmd[:2], str(tmp_path / "nothing")], capture_output=True, text=True)
    assert proc.returncode == INPUT_ERROR and "no config.yaml there" in proc.stderr


def same(a, b) -> bool:
    """Equal nested dicts and lists of tensors and plain values."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if torch.is_tensor(a):
        return torch.is_tensor(b) and torch.equal(a, b)
    return a == b


@pytest.mark.parametrize(
    "driver", ["overlap=true eval_worker=false", "collector=lean overlap=false eval_worker=true"]
)
def test_overlapped_steps_train_exactly_as_the_collector(tmp_path, driver):
    # The env stepping in a second process while the updates run, or stepped by the loop
    # itself instead of TorchRL's Collector, and the evaluations made in a child process,
    # must change nothing but the wall time: same feedback, corrections, losses, success,
    # final networks and checkpoint.
    runs, states = {}, {}
    for overlap, setting in (("false", "collector=torchrl eval_worker=false"), ("true", driver)):
        run_dir = tmp_path / overlap
        short = ("total_steps=300", "eval_interval=150", "eval_episodes=2")
        train(run_dir, *setting.split(), *short, "env.max_episode_steps=100")
        evals = read_scalars(run_dir, prefix="eval/")
        episodes = read_scalars(run_dir, prefix="episode/")
        models = torch.load(run_dir / "models.pt", weights_only=True)
        checkpoint, _ = load_checkpoint(run_dir / "checkpoint.pt")
        runs[overlap] = evals, episodes, models
        states[overlap] = checkpoint
    (evals_c, episodes_c, models_c), (evals_o, episodes_o, models_o) = runs["false"], runs["true"]
    assert (
        states["false"]["counters"]
        == states["true"]["counters"]
        == {
            "step": 300,
            "episode": len(episodes_c),
        }
    )
    # the teacher's step count and random stream, where they were
    assert same(states["false"]["teacher"], states["true"]["teacher"])
    assert list(evals_c) == [150, 300] and list(episodes_c) == list(episodes_o)
    assert len(episodes_c) >= 2  # episodes ended, so resets went through the worker
    for step in evals_c:
        row_c, row_o = dict(evals_c[step]), dict(evals_o[step])
        row_c.pop("wall_time"), row_o.pop("wall_time")
        assert row_c == row_o
    assert episodes_c == episodes_o
    params_c = models_c["payload"]["policy"]
    params_o = models_o["payload"]["policy"]
    assert params_c.keys() == params_o.keys()
    assert all(torch.equal(params_c[k], params_o[k]) for k in params_c)


def test_loading_a_malformed_checkpoint_is_refused(tmp_path):
    (tmp_path / "models.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_policy(tmp_path)
    torch.save({"something": 1}, tmp_path / "models.pt")
    with pytest.raises(ValueError, match="not a torchrl_coach checkpoint"):
        load_policy(tmp_path)


def test_resume_continues_from_the_last_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    train(run_dir, "method=d_coach", "total_steps=600", "eval_interval=300", "eval_episodes=1")
    from torchrl_coach.runs.checkpoint import load_checkpoint

    payload, meta = load_checkpoint(run_dir / "checkpoint.pt")
    assert payload["counters"]["step"] == 600 and meta["method"] == "d_coach"
    corrections = payload["updater"]["counts"]["corrections"]
    # what a run killed after its checkpoint leaves behind: rows the resumed run must drop
    stale_csv = run_dir / "logs/scalars/episode/index.csv"
    with stale_csv.open("a") as f:
        f.write("601,99.0\n")
    train(tmp_path / "hydra", f"resume={run_dir}", "total_steps=900")
    indices = [float(line.split(",")[1]) for line in stale_csv.read_text().splitlines()]
    assert 99.0 not in indices and indices == sorted(set(indices))  # each episode once
    evals = read_scalars(run_dir, prefix="eval/")
    assert list(evals) == [300, 600, 900]
    assert evals[900]["cumulative_corrections"] > corrections
    payload, _ = load_checkpoint(run_dir / "checkpoint.pt")
    assert payload["counters"]["step"] == 900
    # a finished run is refused before its logs are touched: a refused command changes nothing
    with stale_csv.open("a") as f:
        f.write("901,99.0\n")
    logs = {p: p.read_bytes() for p in run_dir.rglob("*.csv")}
    proc = train(tmp_path / "hydra2", f"resume={run_dir}", "total_steps=900", check=False)
    assert proc.returncode == INPUT_ERROR and "already holds 900" in proc.stderr
    assert {p: p.read_bytes() for p in run_dir.rglob("*.csv")} == logs


def test_resume_refuses_a_foreign_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    train(run_dir, "method=d_coach", "total_steps=100", "eval_interval=100", "eval_episodes=1")
    # pretend the run was made on another task: its checkpoint must be refused
    config = (run_dir / "config.yaml").read_text().replace("name: plate-slide", "name: drawer-open")
    (run_dir / "config.yaml").write_text(config)
    proc = train(tmp_path / "hydra", f"resume={run_dir}", "total_steps=600", check=False)
    assert proc.returncode != 0
    assert "task='plate-slide'" in proc.stderr and "refusing" in proc.stderr


@pytest.mark.parametrize("env", ["kuka_push_box", "kuka_park_box"])
def test_short_bd_coach_run_on_kuka(tmp_path, env):
    train(
        tmp_path,
        f"env={env}",
        "error_magnitude=0.5",
        "total_steps=300",
        "eval_interval=300",
        "eval_episodes=1",
    )
    row = read_scalars(tmp_path, prefix="eval/")[300]
    assert row["cumulative_corrections"] > 0 and math.isfinite(row["loss_human_model"])
    _, _, meta = load_policy(tmp_path)
    assert meta["task"] == env.replace("_", "-") and meta["action_dim"] == 2
    assert meta["observation_dim"] == 7


@pytest.mark.parametrize("overlap", ["false", "true"])  # true: the oracle runs in a worker
def test_training_prints_neither_warning(tmp_path, overlap):
    # TorchRL's FutureWarning about policy transforms and Meta-World's "Constant(s) may be
    # too high" (hit within the first steps of plate-slide's oracle); -W default shows each
    # warning once, as a user's Python does.
    cmd = [
        sys.executable,
        "-W",
        "default",
        str(ROOT / "recipes" / "train.py"),
        f"hydra.run.dir={tmp_path}",
        "progress=false",
        "total_steps=200",
        "eval_interval=200",
        "eval_episodes=1",
        f"overlap={overlap}",
    ]
    proc = forked.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "auto_register_policy_transforms" not in proc.stderr, proc.stderr[-3000:]
    assert "Constant(s) may be too high" not in proc.stderr, proc.stderr[-3000:]


def test_metrics_rows_of_an_episode_and_an_evaluation():
    from torchrl_coach.runs.tracking import episode_metrics, eval_metrics

    assert episode_metrics(3, 40, 10, True) == {
        "episode/feedback_rate": 25.0,
        "episode/success": 1.0,
        "episode/length": 40.0,
        "episode/index": 3.0,
    }
    row = eval_metrics(
        2500,
        7,
        {"success_rate": 0.4, "return": 12.5, "episode_length": 300.0},
        feedback_rate=80.0,
        corrections=2000,
        buffer_size=1500,
        wall_time=9.5,
        # a many-seeds run marks "no such update since the last evaluation" with NaN
        losses={"loss_single_update": 0.25, "loss_human_model": float("nan")},
        teacher={"feedback_probability": 0.87},
    )
    assert row == {
        "eval/step": 2500.0,
        "eval/episode": 7.0,
        "eval/success_rate": 0.4,
        "eval/return": 12.5,
        "eval/episode_length": 300.0,
        "eval/feedback_rate": 80.0,
        "eval/cumulative_corrections": 2000.0,
        "eval/buffer_size": 1500.0,
        "eval/feedback_probability": 0.87,
        "eval/loss_single_update": 0.25,
        "eval/wall_time": 9.5,
    }
