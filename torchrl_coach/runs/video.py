"""Evaluation videos: one greedy episode rendered offscreen every N evaluations.

The frames come from TorchRL's own recording pieces: :class:`~torchrl.record.PixelRenderTransform`
calls the env's ``render()`` (``render_mode="rgb_array"``; MuJoCo renders offscreen, through
OSMesa with ``MUJOCO_GL=osmesa`` on a machine without a GPU) into ``"pixels"``, and
:class:`~torchrl.record.VideoRecorder` gathers them and hands the episode to a logger's
``log_video`` on :meth:`~torchrl.record.VideoRecorder.dump`.

The logger end is :class:`Mp4VideoWriter`, not TorchRL's ``CSVLogger``: ``CSVLogger`` writes
``.mp4`` only through torchcodec, which needs the system's FFmpeg libraries, and otherwise
saves raw tensors (``.pt``) that no player opens. PyAV's wheels carry their own FFmpeg, so
the episode is encoded here with imageio's ``pyav`` plugin (H.264) into
``<run>/logs/videos/video_<step>.mp4``, beside the CSV logs, and uploaded from that file to
W&B when the run logs there.

The episode is played in an env of its own (seeded apart from the training and evaluation
envs), after the evaluation: switching videos on does not change any logged metric.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModule
from torchrl.envs import Compose, EnvBase, ExcludeTransform, TransformedEnv
from torchrl.record import PixelRenderTransform, VideoRecorder
from torchrl.record.loggers import Logger

from torchrl_coach import settings
from torchrl_coach.runs.experiment import evaluate, make_base_env
from torchrl_coach.runs.tracking import LOG_SUBDIR

#: Seed offset of the env the videos are played in (training: seed, evaluation: seed + 1_000_003).
VIDEO_SEED_OFFSET = 2_000_003
#: VideoRecorder tag: the file name stem (``video_<step>.mp4``) and, under ``eval/``, the W&B key.
VIDEO_TAG = "video"


def check_video_config(cfg: DictConfig) -> None:
    """Raises ``ValueError`` for a bad ``video`` block, before any work is done."""
    video = cfg.get("video")
    if video is None:
        return
    problems = []
    every = video.get("every_n_evals", 0)
    for key, low in (("every_n_evals", 0), ("fps", 1), ("downsample", 1)):
        try:
            settings.integer(video.get(key, low), f"video.{key}", low)
        except ValueError as err:
            problems.append(str(err))
    if isinstance(every, int) and every > 0 and int(cfg.get("num_seeds", 1)) > 1:
        problems.append(
            "video.every_n_evals > 0 records single runs only; set num_seeds=1 "
            f"(got num_seeds={cfg.num_seeds})."
        )
    if problems:
        raise ValueError("invalid configuration:\n  - " + "\n  - ".join(problems))


def _downsample(frame: np.ndarray, factor: int) -> np.ndarray:
    # Keeping every factor-th row and column bounds the memory of an episode's frames
    # (500 Meta-World frames of 480 x 480 x 3 bytes are 345 MB; 86 MB with factor 2).
    return np.ascontiguousarray(frame[::factor, ::factor])


class Mp4VideoWriter:
    """The ``log_video`` end of a TorchRL logger: one ``.mp4`` per call, and to W&B.

    :class:`~torchrl.record.VideoRecorder` needs only this method of its logger.

    Args:
        video_dir: where the files go (created on the first video).
        wandb_logger: TorchRL's ``WandbLogger`` of the run, or ``None``.
    """

    def __init__(self, video_dir: str | Path, wandb_logger: Logger | None = None) -> None:
        self.video_dir = Path(video_dir)
        self.wandb_logger = wandb_logger
        self.paths: list[Path] = []

    def log_video(
        self, name: str, video: torch.Tensor, step: int | None = None, fps: int = 30, **kwargs: Any
    ) -> Path:
        """Encodes ``video`` (``(1, T, C, H, W)`` uint8, VideoRecorder's layout) as H.264."""
        import imageio.v3 as iio

        frames = video.reshape(-1, *video.shape[-3:]).permute(0, 2, 3, 1).numpy()
        # H.264 in yuv420p needs even sides: drop a last odd row/column.
        height, width = frames.shape[1] // 2 * 2, frames.shape[2] // 2 * 2
        frames = np.ascontiguousarray(frames[:, :height, :width])
        self.video_dir.mkdir(parents=True, exist_ok=True)
        path = self.video_dir / f"{name}_{step if step is not None else len(self.paths)}.mp4"
        iio.imwrite(path, frames, plugin="pyav", codec="libx264", fps=fps)
        self.paths.append(path)
        if self.wandb_logger is not None:
            import wandb

            # The file is already encoded; TorchRL's WandbLogger.log_video would re-encode the
            # raw frames through moviepy, which is not a dependency. log_metrics puts the
            # video on the step axis of the eval scalars (in their row, with tracking's logger).
            self.wandb_logger.log_metrics(
                {f"eval/{name}": wandb.Video(str(path), format="mp4")},
                step=step,
            )
        return path


class EvalVideo:
    """Records one greedy episode every ``every_n_evals`` evaluations.

    Args:
        env: a ``TransformedEnv`` whose transforms include ``recorder``.
        recorder: the :class:`~torchrl.record.VideoRecorder` gathering its frames.
        writer: where the videos go.
        every_n_evals: record at the ``N``-th, ``2N``-th, ... evaluation.
        evals_done: evaluations already made (a resumed run keeps its cadence).
    """

    def __init__(
        self,
        env: EnvBase,
        recorder: VideoRecorder,
        writer: Mp4VideoWriter,
        every_n_evals: int,
        evals_done: int = 0,
    ) -> None:
        self.env = env
        self.recorder = recorder
        self.writer = writer
        self.every_n_evals = int(every_n_evals)
        self.evals = int(evals_done)

    def maybe_record(self, policy: TensorDictModule, step: int) -> Path | None:
        """Call once per evaluation: plays and saves an episode when one is due."""
        self.evals += 1
        if self.evals % self.every_n_evals:
            return None
        evaluate(policy, self.env, 1)  # the rollout feeds the recorder, frame by frame
        self.recorder.dump(step=step)
        return self.writer.paths[-1] if self.writer.paths else None

    def close(self) -> None:
        self.env.close()


def make_eval_video(
    cfg: DictConfig, run_dir: str | Path, loggers: list[Logger], evals_done: int = 0
) -> EvalVideo | None:
    """The run's :class:`EvalVideo`, or ``None`` when ``video.every_n_evals`` is 0."""
    check_video_config(cfg)
    video = cfg.get("video")
    if video is None or int(video.get("every_n_evals", 0)) == 0:
        return None
    if importlib.util.find_spec("av") is None:  # fail now, not at the first video
        raise ImportError('video.every_n_evals > 0 needs PyAV: pip install -e ".[video]"')
    wandb_logger = None
    if cfg.logger.backend == "wandb":
        from torchrl.record.loggers.wandb import WandbLogger

        wandb_logger = next((lg for lg in loggers if isinstance(lg, WandbLogger)), None)
    writer = Mp4VideoWriter(Path(run_dir) / LOG_SUBDIR / "videos", wandb_logger)
    recorder = VideoRecorder(
        logger=writer, tag=VIDEO_TAG, skip=1, make_grid=False, fps=int(video.fps)
    )
    base = make_base_env(cfg, int(cfg.seed) + VIDEO_SEED_OFFSET, render_mode="rgb_array")
    transforms = Compose(
        PixelRenderTransform(
            preproc=functools.partial(_downsample, factor=int(video.get("downsample", 1)))
        ),
        recorder,
        # The recorder holds the frames; dropping them afterwards keeps the rollout's stacked
        # tensordict small.
        ExcludeTransform("pixels"),
    )
    return EvalVideo(
        TransformedEnv(base, transforms), recorder, writer, video.every_n_evals, evals_done
    )
