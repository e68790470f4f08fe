"""The many-seeds loop of ``recipes/train.py`` (``num_seeds > 1``).

The library gives the pieces (:mod:`torchrl_coach.runs.many_seeds`: the stacked
run, its steps with or without ``overlap``, its checkpoint); this module is the
recipe's loop around them: episodes and evaluations logged per seed through
TorchRL's loggers, the N policies evaluated together
(:func:`~torchrl_coach.runs.experiment.evaluate_stacked`), the aggregate across
seeds logged through a CSV logger of the run folder, a checkpoint at every
evaluation, Ctrl-C / SIGTERM handled as in the single run.
"""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl._utils import timeit
from tqdm import tqdm

from torchrl_coach.runs.checkpoint import checkpoint_bytes, write_atomically
from torchrl_coach.runs.evaluations import Evaluations, EvaluationWorker, make_all
from torchrl_coach.runs.experiment import evaluate_stacked
from torchrl_coach.runs.interrupt import StopRequest
from torchrl_coach.runs.many_seeds import (
    VECTORIZED_CHECKPOINT,
    VectorizedSteps,
    build_vectorized_run,
    restore_vectorized_state,
    save_run_models,
)
from torchrl_coach.runs.tracking import (
    AGGREGATE_PREFIX,
    discard_rows_after,
    episode_metrics,
    eval_columns,
    eval_metrics,
    finish,
    log_metrics,
    make_loggers,
)
from torchrl_coach.runs.workers import resolve_eval_worker, resolve_overlap
from torchrl_coach.teachers.noise import noise_metrics


def _std(values: torch.Tensor) -> float:
    # Sample standard deviation across seeds; 0 for a single seed.
    return float(values.std()) if values.numel() > 1 else 0.0


def train_many_seeds(cfg: DictConfig, run_dir: str | Path) -> dict[str, Any]:
    """``recipes/train.py`` for ``num_seeds`` runs at once.

    Writes per run ``<run_dir>/seed_<seed>/`` (the single run's CSV logs and
    ``models.pt``) and, per evaluation, the aggregate across seeds in the run
    folder's own CSV logs, ``<run_dir>/logs/scalars/aggregate/``: ``num_seeds``,
    ``success_rate_mean`` / ``_std``, ``feedback_rate_mean`` / ``_std`` (sample
    standard deviations across seeds) and ``wall_time``
    (``tracking.read_scalars(run_dir, prefix="aggregate/")`` reads them). A resumed
    run appends to the logs as a single run does, after dropping the rows the stopped one
    wrote past its last checkpoint (``tracking.discard_rows_after``).
    """
    torch.set_num_threads(int(cfg.num_threads))
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    in_worker = resolve_eval_worker(cfg)  # the eval envs are then made in the worker only
    run = build_vectorized_run(cfg, eval_envs=not in_worker)
    updater, seeds, n = run.updater, run.seeds, len(run.seeds)
    total, interval = int(cfg.total_steps), int(cfg.eval_interval)
    done_steps, episode = 0, torch.zeros(n, dtype=torch.long)
    if cfg.get("resume"):
        # Networks, optimizers, buffers, teacher streams and counters of the last
        # evaluation; the envs start new episodes, as a resumed single run does.
        try:
            done_steps, episode = restore_vectorized_state(run, run_dir)
            if done_steps >= total:  # refused before any log is touched
                raise ValueError(f"the run already holds {done_steps} >= total_steps steps.")
            discard_rows_after(run_dir, done_steps)  # the stopped run's steps past it
        except Exception:
            run.close()
            raise
    else:
        OmegaConf.save(cfg, run_dir / "config.yaml")
    loggers = [
        make_loggers(cfg, run_dir / f"seed_{s}", name=f"{run_dir.name}_seed{s}", seed=s)
        for s in seeds
    ]
    # the aggregate across seeds: CSV only, as W&B aggregates a group's seeds itself
    aggregate_loggers = make_loggers(cfg, run_dir, name=run_dir.name, csv_only=True)
    zeros = partial(torch.zeros, n, dtype=torch.long)
    episode_steps, episode_corrections, interval_corrections = (zeros() for _ in range(3))
    interval_steps = 0
    last = {"success_rate": float("nan")}
    # The evaluations (eval_worker=auto: in a child process where a second core is free,
    # the same results), their rows and checkpoints logged and written in step order
    worker = None
    if in_worker:
        worker = EvaluationWorker(
            partial(make_all, run.eval_env_factories),
            updater.policy,
            int(cfg.eval_episodes),
            evaluate_fn=evaluate_stacked,
        )
    evaluations = Evaluations(
        updater.policy,
        run.eval_envs,
        int(cfg.eval_episodes),
        evaluate_fn=evaluate_stacked,
        worker=worker,
        checkpoint_path=run_dir / VECTORIZED_CHECKPOINT,
    )

    def log_evaluation(results: list, step: int, rows: list, feedback_rate, wall: float) -> None:
        for r in range(n):
            log_metrics(loggers[r], {**rows[r], **eval_columns(results[r])}, step)
        success = torch.tensor([res["success_rate"] for res in results], dtype=torch.float64)
        aggregate = {
            "num_seeds": n,
            "success_rate_mean": float(success.mean()),
            "success_rate_std": _std(success),
            "feedback_rate_mean": float(feedback_rate.mean()),
            "feedback_rate_std": _std(feedback_rate),
            "wall_time": wall,
        }
        log_metrics(
            aggregate_loggers, {f"{AGGREGATE_PREFIX}{k}": v for k, v in aggregate.items()}, step
        )
        last.update(
            success_rate=float(success.mean()),
            success_rate_std=_std(success),
            per_seed={s: res for s, res in zip(seeds, results)},
        )

    def state(step: int) -> bytes:
        payload = {
            "updater": updater.state_dict(),
            "teacher": run.teacher.state_dict(),
            "step": step,
            "episode": episode.clone(),
            "seeds": seeds,
        }
        return checkpoint_bytes(payload, {**run.meta, "num_seeds": n})

    # before the progress bar, whose monitor thread would make the env worker be spawned
    # (seconds) instead of forked (torchrl_coach.envs.env_worker.worker_start_method)
    steps = VectorizedSteps(
        run,
        total - done_steps,
        overlap=resolve_overlap(cfg),
        envs_in_process=int(cfg.get("envs_in_process", 0)),
    )
    start = time.perf_counter()
    pbar = tqdm(
        total=total, initial=done_steps, disable=not cfg.progress, unit="step", desc=f"{n} seeds"
    )
    stop = StopRequest()  # Ctrl-C, SIGTERM: end this step, save the run there, exit
    try:
        for step, (data, info) in enumerate(steps, start=done_steps + 1):
            corrected = info["corrected"].long()
            episode_steps += 1
            episode_corrections += corrected
            interval_corrections += corrected
            interval_steps += 1
            done = data["next", "done"].reshape(n)
            if bool(done.any()):
                success = data["next", "success"].reshape(n)
                for r in done.nonzero().squeeze(-1).tolist():
                    episode[r] += 1
                    metrics = episode_metrics(
                        int(episode[r]),
                        int(episode_steps[r]),
                        int(episode_corrections[r]),
                        bool(success[r]),
                    )
                    evaluations.later(partial(log_metrics, loggers[r], metrics, step))
                episode_steps[done] = 0
                episode_corrections[done] = 0

            if step % interval == 0 or step == total:
                mean_losses = updater.pop_losses()
                feedback_rate = 100.0 * interval_corrections.double() / interval_steps
                wall = time.perf_counter() - start
                lengths = updater.buffer.lengths()
                rows = [  # each run's columns of this step; the results come later
                    eval_metrics(
                        step,
                        int(episode[r]),
                        {},
                        feedback_rate=float(feedback_rate[r]),
                        corrections=int(updater.counts["corrections"][r]),
                        buffer_size=int(lengths[r]),
                        wall_time=wall,
                        losses={k: float(v[r]) for k, v in mean_losses.items()},
                        teacher={
                            "feedback_probability": run.teacher.probability(),
                            **noise_metrics(run.teacher, r),  # teacher.noise's counts
                        },
                    )
                    for r in range(n)
                ]
                with timeit("vec/eval"):  # every run's evaluate, one stacked forward per step
                    evaluations.evaluate(
                        partial(
                            log_evaluation,
                            step=step,
                            rows=rows,
                            feedback_rate=feedback_rate,
                            wall=wall,
                        ),
                        state(step) if cfg.checkpoint else None,  # written after the rows
                    )
                interval_steps = 0
                interval_corrections.zero_()
            elif stop.requested and cfg.checkpoint:
                evaluations.finish()  # their rows and checkpoints first
                write_atomically(run_dir / VECTORIZED_CHECKPOINT, state(step))
            evaluations.poll()
            pbar.update(1)
            if step % 50 == 0 or step == total:
                success = last["success_rate"]
                pbar.set_postfix(
                    success="-" if success != success else f"{success:.0%}",  # nan: no eval yet
                    feedback=f"{run.teacher.feedback_rate:.0%}",
                    buffer=f"{int(updater.buffer.lengths().float().mean())}/{updater.buffer.capacity}",
                    refresh=False,
                )
            if stop.requested:
                break
    finally:
        stop.restore()
        pbar.close()
        steps.shutdown()
        evaluations.close()
        run.close()
        save_run_models(run, run_dir)
        for logger_list in (*loggers, aggregate_loggers):
            finish(logger_list)
    if stop.requested:
        stop.exit(run_dir, step, saved=bool(cfg.checkpoint))
    return last
