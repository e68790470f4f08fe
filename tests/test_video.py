"""Evaluation videos of recipes/train.py (video.every_n_evals): files, frames, W&B, no side effects."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import forked
import pytest
from omegaconf import OmegaConf

from torchrl_coach.runs.tracking import read_scalars
from torchrl_coach.runs.video import check_video_config

ROOT = Path(__file__).resolve().parents[1]
EPISODE_STEPS = 10
TINY = [
    "total_steps=20",
    "eval_interval=10",
    "eval_episodes=1",
    f"env.max_episode_steps={EPISODE_STEPS}",
    "progress=false",
]


def train(run_dir: Path, *overrides: str) -> None:
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    env.pop("WANDB_API_KEY", None)
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"hydra.run.dir={run_dir}"]
    proc = forked.run([*cmd, *TINY, *overrides], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]


def read_video(path: Path):
    iio = pytest.importorskip("imageio.v3")
    pytest.importorskip("av", reason='PyAV writes the videos: pip install -e ".[test]"')
    return iio.imread(path, plugin="pyav"), iio.immeta(path, plugin="pyav")


def metrics(run_dir: Path) -> dict:
    return {
        step: {k: v for k, v in row.items() if k != "wall_time"}
        for step, row in read_scalars(run_dir, prefix="eval/").items()
    }


def test_videos_every_eval_and_every_second_eval_to_wandb(tmp_path):
    pytest.importorskip("av", reason='PyAV writes the videos: pip install -e ".[test]"')
    every = tmp_path / "every"
    train(every, "video.every_n_evals=1", "video.fps=25")
    videos = sorted((every / "logs" / "videos").glob("*.mp4"))
    assert [p.name for p in videos] == ["video_10.mp4", "video_20.mp4"]
    for path in videos:
        frames, meta = read_video(path)
        assert path.stat().st_size > 1000
        assert meta["fps"] == 25
        # the reset frame and one per step, unless the episode succeeds before its end
        assert 2 <= len(frames) <= EPISODE_STEPS + 1
        assert frames.shape[1:] == (240, 240, 3)  # 480 x 480 renders, downsample=2
        for frame in frames:
            assert frame.std() > 10, "a blank frame"
            assert 20 < frame.mean() < 235, "a blank frame"

    # W&B run (offline), a video at the second evaluation only
    second = tmp_path / "second"
    train(second, "video.every_n_evals=2", "logger=wandb")
    assert [p.name for p in (second / "logs" / "videos").glob("*.mp4")] == ["video_20.mp4"]
    uploaded = list((second / "wandb").rglob("media/videos/eval/video_*.mp4"))
    assert len(uploaded) == 1 and uploaded[0].stat().st_size > 1000
    # the video episodes run in an env of their own: the run that recorded at step 10 and the
    # one that did not logged the same numbers afterwards
    assert metrics(every) == metrics(second)


def test_video_config_is_checked():
    base = {"video": {"every_n_evals": 1, "fps": 40, "downsample": 2}, "num_seeds": 1}
    check_video_config(OmegaConf.create(base))
    check_video_config(OmegaConf.create({**base, "video": {"every_n_evals": 0}, "num_seeds": 8}))
    bad = [
        ({"video": {**base["video"], "every_n_evals": -1}}, "every_n_evals"),
        ({"video": {**base["video"], "fps": 0}}, "video.fps"),
        ({"video": {**base["video"], "downsample": 0.5}}, "video.downsample"),
        ({"num_seeds": 4}, "single runs only"),
    ]
    for change, message in bad:
        with pytest.raises(ValueError, match=message):
            check_video_config(OmegaConf.create({**base, **change}))
