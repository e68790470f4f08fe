"""Evaluate a saved policy again, without a teacher.

    python recipes/evaluate.py runs/plate-slide/bd_coach/<date>_seed0 --episodes 20
    python recipes/evaluate.py <folder of a downloaded W&B model artifact> --wandb

Reads ``models.pt`` (and ``config.yaml`` for the environment settings) of a run
folder and prints the success rate over fresh episodes. ``--wandb`` also logs the
result as a W&B run of ``job_type`` ``eval`` in the training run's group (its
``logger.*`` settings, or those of ``configs/logger/wandb.yaml``), at the run's
``total_steps``; its files go to ``<run folder>/evaluation/``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_coach.runs.cli import report_errors
from torchrl_coach.runs.experiment import EVAL_SEED_OFFSET, evaluate, load_policy, make_base_env
from torchrl_coach.runs.tracking import finish, log_metrics, logger_problems, make_wandb_logger

WANDB_DEFAULTS = Path(__file__).resolve().parents[1] / "configs" / "logger" / "wandb.yaml"


@report_errors  # a missing or refused models.pt: one "error: ..." line
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path, help="a run folder (holding models.pt)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=None, help="env seed (default: the run's)")
    parser.add_argument(
        "--wandb", action="store_true", help="also log the result to W&B (job_type eval)"
    )
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if not (args.run_dir / "config.yaml").is_file():
        raise ValueError(f"{args.run_dir}: no config.yaml there; is it a run folder?")
    policy, _, meta = load_policy(args.run_dir)
    cfg = OmegaConf.load(args.run_dir / "config.yaml")
    if args.wandb:  # the training's project, group and tags when it logged to W&B
        saved = cfg.logger if cfg.get("logger", {}).get("backend") == "wandb" else {}
        cfg.logger = OmegaConf.merge(OmegaConf.load(WANDB_DEFAULTS), saved)
        if problems := logger_problems(cfg):
            parser.error("; ".join(problems))
    seed = args.seed if args.seed is not None else int(cfg.seed) + 2 * EVAL_SEED_OFFSET
    result = evaluate(policy, make_base_env(cfg, seed), args.episodes)
    if args.wandb:
        cfg.resume, cfg.eval_episodes = None, args.episodes  # a new W&B run, its own episodes
        logger = make_wandb_logger(
            cfg, args.run_dir / "evaluation", "evaluate", seed=int(cfg.seed), job_type="eval"
        )
        metrics = {f"eval/{k}": v for k, v in result.items()}
        log_metrics([logger], {**metrics, "eval/env_seed": seed}, step=int(cfg.total_steps))
        finish([logger])
    print(json.dumps({"task": meta["task"], "method": meta["method"], **result}, indent=2))


if __name__ == "__main__":
    main()
