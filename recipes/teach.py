"""Teach the robot yourself: corrections from a keyboard or a gamepad, live.

    python recipes/teach.py                                   # KUKA push-box, BD-COACH, keys
    python recipes/teach.py teacher=gamepad                   # the same with a gamepad
    python recipes/teach.py env=kuka_park_box error_magnitude=0.3
    python recipes/teach.py env=plate_slide error_magnitude=0.1 speed=0.5
    python recipes/teach.py resume=runs/teach/kuka-push-box/bd_coach/<date>   # continue

A window shows the scene and a heads-up display; keys (shown in the window and
in docs/teaching.md) correct the arm per action dimension while the method
learns. Space pauses, Backspace restarts the episode, Esc saves and quits.
The session is checkpointed every ``checkpoint_every_s`` seconds and on quit,
Ctrl-C and SIGTERM; ``resume=<run folder>`` continues it. Metrics go to
``<run folder>/logs/scalars/*.csv`` (and W&B with ``logger=wandb``, the networks and
the corrections buffer as artifacts at the end), the final networks to ``models.pt``.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.cli import report_errors
from torchrl_coach.runs.experiment import save_models
from torchrl_coach.runs.tracking import (
    discard_rows_after,
    finish,
    log_corrections,
    make_loggers,
)
from torchrl_coach.teaching.build import build_session, validate_teach_config
from torchrl_coach.teaching.snapshots import BUFFER_DIR


def saved_buffer(session) -> Path | None:
    """The buffer snapshot the session's checkpoint names (None: no checkpoint, or empty)."""
    if not session.checkpoint_path.is_file():
        return None
    payload, _ = load_checkpoint(session.checkpoint_path)
    name = payload.get("buffer_snapshot")
    return None if name is None else session.run_dir / BUFFER_DIR / name


@hydra.main(config_path="../configs", config_name="teach", version_base="1.3")
@report_errors  # bad input: one "error: ..." line, no traceback (HYDRA_FULL_ERROR=1 for it)
def main(cfg: DictConfig) -> dict:
    validate_teach_config(cfg)  # bad input fails here, before a window opens
    torch.set_num_threads(int(cfg.num_threads))
    # A resumed session keeps writing to its own folder (checkpoint, buffer, logs).
    run_dir = Path(cfg.resume) if cfg.resume else Path(HydraConfig.get().runtime.output_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    loggers = make_loggers(cfg, run_dir, name=run_dir.name, job_type="teach")
    session = build_session(cfg, run_dir, loggers=loggers)
    if cfg.resume is None:
        OmegaConf.save(cfg, run_dir / "config.yaml")
    else:
        OmegaConf.save(cfg, run_dir / f"config.resume{session.state.resumes}.yaml")
        # the killed session's rows past its checkpoint; safe here, as TorchRL's CSV logger
        # opens its files at the first row it logs
        discard_rows_after(run_dir, session.step)
        print(
            f"resuming {run_dir}: step {session.step}, episode {session.episode}, "
            f"{session.run.updater.counts['corrections']} corrections"
        )

    start = time.perf_counter()
    try:
        result = session.run_loop()  # saves its checkpoint on the way out, whatever ends it
    finally:
        save_models(session.run, run_dir)
        if cfg.logger.backend == "wandb":  # the person's corrections, as last checkpointed
            log_corrections(loggers, saved_buffer(session), corrections=len(session.run.buffer))
        finish(loggers)
    timings = {k: sorted(v) for k, v in session.timings.items() if v}
    summary = ", ".join(
        f"{k} median {1e3 * v[len(v) // 2]:.1f} ms / p99 {1e3 * v[int(0.99 * (len(v) - 1))]:.1f} ms"
        for k, v in timings.items()
    )
    print(
        f"session ended ({result['reason']}) after {time.perf_counter() - start:.0f} s: "
        f"step {result['step']}, {result['episodes']} episodes, "
        f"{result['corrections']} corrections; saved in {run_dir}"
        + (f"\nper frame: {summary}" if summary else "")
    )
    return result


if __name__ == "__main__":
    main()
