"""Where a run's work goes: this process, or child processes beside it.

``overlap`` (the env in an :class:`~torchrl_coach.envs.env_worker.EnvWorker`) and
``eval_worker`` (the evaluations in an
:class:`~torchrl_coach.runs.evaluations.EvaluationWorker`) are ``true``, ``false`` or
``auto``; the recipes read them through :func:`resolve_overlap` and
:func:`resolve_eval_worker`. Either way the run trains and logs the same, bit for bit.
"""

from __future__ import annotations

import os

from omegaconf import DictConfig

from torchrl_coach.trainers.schedule import METHODS


def available_cores() -> int:
    """The cores this process may run on (a SLURM or taskset allocation, not the machine's)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


#: ``overlap=auto`` and ``eval_worker=auto`` start a child process only for runs of at least
#: this many steps: a forked child starts in about 0.2 s, a spawned one (where this process
#: has other threads, e.g. a W&B client's) in about 4 s (``benchmarks/bench_env_worker.py``),
#: and overlapping saves about 1 ms per step (``benchmarks/bench_recipe.py``).
AUTO_MIN_STEPS = 5000


def _worth_a_child(cfg: DictConfig) -> bool:
    return available_cores() >= 2 and int(cfg.total_steps) >= AUTO_MIN_STEPS


def resolve_overlap(cfg: DictConfig) -> bool:
    """``overlap`` as a bool: ``auto`` is true where overlapping can pay and is allowed.

    It pays with a second core for the env's process on a run long enough to win back
    the child's start (the training is the same either way, bit for bit:
    ``tests/test_recipe.py``, ``tests/test_vectorized_steps.py``), and is allowed for the
    COACH methods with the simulated teacher, the recipe's own collector and, for many
    seeds, not with ``batched_env=parallel``.
    """
    overlap = cfg.get("overlap", False)
    if overlap != "auto":
        return bool(overlap)
    return (
        _worth_a_child(cfg)
        and cfg.method.name in METHODS
        and cfg.teacher.kind == "simulated"
        and cfg.get("collector", "lean") == "lean"
        and (int(cfg.get("num_seeds", 1)) == 1 or cfg.get("batched_env", "vector") != "parallel")
    )


def resolve_eval_worker(cfg: DictConfig) -> bool:
    """``eval_worker`` as a bool: ``auto`` is true where this process may use 2+ cores, on
    runs of :data:`AUTO_MIN_STEPS` steps or more (:mod:`~torchrl_coach.runs.evaluations`:
    the same results, beside the training)."""
    value = cfg.get("eval_worker", False)
    return _worth_a_child(cfg) if value == "auto" else bool(value)
