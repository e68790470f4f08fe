"""Train a policy with D-COACH or BD-COACH and the thesis' simulated teacher.

    python recipes/train.py                                  # BD-COACH on plate-slide
    python recipes/train.py method=d_coach env=drawer_open error_magnitude=0.01
    python recipes/train.py -m seed=0,1,2                    # a Hydra multirun
    python recipes/train.py resume=runs/plate-slide/bd_coach/<run>   # continue a run

Every ``eval_interval`` steps the policy runs ``eval_episodes`` episodes
without the teacher; metrics go to ``<run folder>/logs/scalars/*.csv`` (and to
W&B with ``logger=wandb``). The final networks are saved in ``models.pt``.
"""

from __future__ import annotations

import logging
import time
from functools import partial
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchrl_coach.runs.cli import report_errors
from torchrl_coach.runs.evaluations import Evaluations, EvaluationWorker
from torchrl_coach.runs.experiment import (
    CHECKPOINT_NAME,
    TrainingSteps,
    build_run,
    restore_run_state,
    run_state_bytes,
    save_models,
    save_run_state,
    validate_config,
)
from torchrl_coach.runs.grid import grid_cell
from torchrl_coach.runs.interrupt import StopRequest
from torchrl_coach.runs.tracking import (
    discard_rows_after,
    episode_metrics,
    eval_columns,
    eval_metrics,
    finish,
    log_metrics,
    make_loggers,
)
from torchrl_coach.runs.video import check_video_config, make_eval_video
from torchrl_coach.runs.workers import resolve_eval_worker, resolve_overlap
from torchrl_coach.settings import teacher_as_saved
from torchrl_coach.teachers.noise import noise_metrics

RESUMABLE_OVERRIDES = ("total_steps", "progress", "eval_interval", "checkpoint")
log = logging.getLogger(__name__)


def resumed_config(cfg: DictConfig) -> DictConfig:
    """The configuration a run was started with, plus the few overrides that may change."""
    path = Path(cfg.resume) / "config.yaml"
    if not path.is_file():
        raise ValueError(f"resume={cfg.resume}: no config.yaml there; is it a run folder?")
    started = OmegaConf.load(path)
    if started.get("teacher") is not None:  # a run saved before a teacher setting existed
        started.teacher = teacher_as_saved(started.teacher)
    # Merged over today's defaults: keys added since the run started keep their defaults. Not
    # in struct mode: the run's task may carry keys today's default task has not.
    saved = OmegaConf.merge(OmegaConf.create(OmegaConf.to_container(cfg)), started)
    for override in HydraConfig.get().overrides.task:
        key, _, _ = override.partition("=")
        if key in RESUMABLE_OVERRIDES:
            saved[key] = cfg[key]
    saved.resume = cfg.resume
    return saved


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
@report_errors  # bad input: one "error: ..." line, no traceback (HYDRA_FULL_ERROR=1 for it)
def main(cfg: DictConfig) -> dict:
    hydra_cfg = HydraConfig.get()
    cell = grid_cell(cfg, hydra_cfg.runtime.output_dir, multirun=hydra_cfg.mode == RunMode.MULTIRUN)
    if cell is not None:  # a cell of a resumable grid (torchrl_coach/runs/grid.py)
        if cell.published() or cell.finished():
            log.info("grid cell %s: already done, skipped", cell.name)
            return {"skipped": cell.name}
        if cell.started():
            cfg.resume = str(cell.run_dir)
    if cfg.resume:
        cfg = resumed_config(cfg)
    validate_config(cfg)  # bad input fails here, before anything is built
    check_video_config(cfg)
    torch.set_num_threads(int(cfg.num_threads))
    run_dir = Path(cfg.resume) if cfg.resume else Path(HydraConfig.get().runtime.output_dir)
    if cfg.num_seeds > 1:  # many seeds in one process, updated together
        from _many_seeds import train_many_seeds  # beside this file

        return train_many_seeds(cfg, run_dir)
    if cfg.method.name == "dagger":  # Algorithm 1: its own loop (an expert, no teacher)
        from torchrl_coach.runs.dagger_training import train_dagger

        return train_dagger(cfg, run_dir)
    run = build_run(cfg)
    counters = {"step": 0, "episode": 0}
    if cfg.resume:  # the networks, optimizers, buffer, teacher and counters of the last eval
        counters = restore_run_state(run, run_dir)
        if counters["step"] >= int(cfg.total_steps):  # refused before any log is touched
            raise ValueError(f"the run already holds {counters['step']} >= total_steps steps.")
        discard_rows_after(run_dir, counters["step"])  # the stopped run's steps past it
    else:
        OmegaConf.save(cfg, run_dir / "config.yaml")
    loggers = make_loggers(cfg, run_dir, name=run_dir.name)
    # None unless video.every_n_evals > 0: an extra greedy episode, rendered, every N evals
    video = make_eval_video(cfg, run_dir, loggers, counters["step"] // int(cfg.eval_interval))

    first_step, episode = counters["step"] + 1, counters["episode"]
    # A collector of one step per batch (the env stepped here, or with collector=torchrl by
    # TorchRL's Collector), or (overlap=true) the env stepping in a second process while this
    # one makes the updates; the steps and updates are the same.
    overlap = resolve_overlap(cfg)  # overlap=auto: true with a second core, where allowed
    log.info("the env steps in %s", "a second process (overlap)" if overlap else "this process")
    steps = TrainingSteps(
        run,
        int(cfg.total_steps) - counters["step"],
        overlap=overlap,
        collector=cfg.get("collector", "lean"),
    )
    # The evaluations (eval_worker=auto: in a child process where a second core is free,
    # the same results), their rows and checkpoints logged and written in step order
    worker = None
    if resolve_eval_worker(cfg):
        worker = EvaluationWorker(run.eval_env_factory, run.policy, int(cfg.eval_episodes))
    evaluations = Evaluations(
        run.policy,
        run.eval_env,
        int(cfg.eval_episodes),
        worker=worker,
        checkpoint_path=run_dir / CHECKPOINT_NAME,
    )
    last_eval = {"success_rate": float("nan")}

    def log_evaluation(results: dict, row: dict, step: int) -> None:
        last_eval.update(results)
        log_metrics(loggers, {**row, **eval_columns(results)}, step)

    episode_steps, episode_corrections = 0, 0
    interval_steps, interval_corrections = 0, 0
    # read once: a DictConfig attribute costs tens of microseconds, every step
    total, interval = int(cfg.total_steps), int(cfg.eval_interval)
    start = time.perf_counter()
    pbar = tqdm(total=total, initial=counters["step"], disable=not cfg.progress, unit="step")
    stop = StopRequest()  # Ctrl-C, SIGTERM: end this step, save the run there, exit
    try:
        for step, (data, info) in enumerate(steps, start=first_step):
            corrected = int(info["corrected"])
            episode_steps += 1
            episode_corrections += corrected
            interval_steps += 1
            interval_corrections += corrected
            if bool(data["next", "done"].any()):
                episode += 1
                success = bool(data["next", "success"].any())
                metrics = episode_metrics(episode, episode_steps, episode_corrections, success)
                evaluations.later(partial(log_metrics, loggers, metrics, step))
                episode_steps, episode_corrections = 0, 0

            if step % interval == 0 or step == total:
                teacher = noise_metrics(run.teacher)
                if hasattr(run.teacher, "probability"):  # P_h of a simulated teacher, noisy or not
                    teacher = {"feedback_probability": run.teacher.probability(), **teacher}
                row = eval_metrics(  # the row's columns of this step; the results come later
                    step,
                    episode,
                    {},
                    feedback_rate=100.0 * interval_corrections / interval_steps,
                    corrections=run.updater.counts["corrections"],
                    buffer_size=len(run.buffer) if run.buffer is not None else 0,
                    wall_time=time.perf_counter() - start,
                    losses=run.updater.pop_losses(),
                    teacher=teacher,
                )
                counters = {"step": step, "episode": episode}
                state = run_state_bytes(run, counters) if cfg.checkpoint else None
                # logged (with the checkpoint after it) when the results are in
                evaluations.evaluate(partial(log_evaluation, row=row, step=step), state)
                if video is not None:
                    video.maybe_record(run.policy, step)
                interval_steps, interval_corrections = 0, 0
            elif stop.requested and cfg.checkpoint:  # (at an evaluation: its checkpoint)
                evaluations.finish()  # their rows and checkpoints first
                save_run_state(run, run_dir, {"step": step, "episode": episode})
            evaluations.poll()
            pbar.update(1)
            if step % 50 == 0 or step == total:
                success = last_eval["success_rate"]
                pbar.set_postfix(
                    success="-" if success != success else f"{success:.0%}",  # nan: no eval yet
                    feedback=f"{run.teacher.feedback_rate:.0%}",
                    buffer=f"{len(run.buffer) if run.buffer is not None else 0}/{cfg.buffer_size}",
                    refresh=False,
                )
            if stop.requested:  # evaluations.close() logs those out and writes their checkpoints
                break
    finally:
        stop.restore()
        pbar.close()
        steps.shutdown()
        evaluations.close()
        if video is not None:
            video.close()
        save_models(run, run_dir)
        finish(loggers)
    if stop.requested:
        stop.exit(run_dir, step, saved=bool(cfg.checkpoint))
    return last_eval


if __name__ == "__main__":
    main()
