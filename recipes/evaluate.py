"""Evaluate a saved policy again, without a teacher.

    python recipes/evaluate.py runs/plate-slide/bd_coach/<date>_seed0 --episodes 20

Reads ``models.pt`` (and ``config.yaml`` for the environment settings) of a run
folder and prints the success rate over fresh episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_coach.cli import report_errors
from torchrl_coach.experiment import EVAL_SEED_OFFSET, evaluate, load_policy, make_base_env


@report_errors  # a missing or refused models.pt: one "error: ..." line
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path, help="a run folder (holding models.pt)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=None, help="env seed (default: the run's)")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if not (args.run_dir / "config.yaml").is_file():
        raise ValueError(f"{args.run_dir}: no config.yaml there; is it a run folder?")
    policy, _, meta = load_policy(args.run_dir)
    cfg = OmegaConf.load(args.run_dir / "config.yaml")
    seed = args.seed if args.seed is not None else int(cfg.seed) + 2 * EVAL_SEED_OFFSET
    result = evaluate(policy, make_base_env(cfg, seed), args.episodes)
    print(json.dumps({"task": meta["task"], "method": meta["method"], **result}, indent=2))


if __name__ == "__main__":
    main()
