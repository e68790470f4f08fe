"""How well a trained BD-COACH human model predicts its teacher where the final policy goes.

    python benchmarks/human_model_agreement.py <run folders> [--episodes 5]

BD-COACH's batch update moves the policy on replayed states by ``e * H(s, pi(s))``: the
human model's feedback replaces the teacher's. This script runs each seed's final policy
alone (deterministic actions, ``--episodes`` episodes on env seeds 10000 + seed, as the
evaluations do) and, at every step, compares ``H(s, pi(s))`` with the feedback the run's
teacher would give there if it always spoke (``P_h = 1``: ``sign(a_oracle - a)`` where the
difference exceeds epsilon, with the run's ``teacher.oracle_action``). It prints, per run:

* ``corrected dims``: the share of (step, dimension) pairs where the teacher would correct,
  and ``saturated``: the share where the oracle's own action lies beyond the action bounds
  (a policy at the bound is corrected there all the same, as the thesis' teacher does);
* ``H . h``: the mean of ``H * h`` over those pairs: 1 when the model gives the full
  correction, 0 when it gives nothing, negative when it pushes the wrong way;
* ``wrong sign``: the share of those pairs with ``H * h < 0``;
* ``|H| where h = 0``: the mean push where the teacher would leave the dimension alone.

``H`` is the label the run's batch update used: for a run with
``human_model_feedback=rounded``, ``round(H)`` (the output says ``round(H)`` then).

A run without a human model (D-COACH) gets the first number only: how far its policy is from
the teacher's where it goes. Where the folder holds a many-seeds run state (``checkpoint.pt``),
``h = 0 stored`` is the share of zero entries of ``h`` in its seeds' final corrections buffers:
what the human model learned from.

Measures the trained models, not the training: run it on finished runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_coach.envs import make_oracle
from torchrl_coach.objectives.corrective import rounded_feedback
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.experiment import load_policy, make_base_env
from torchrl_coach.runs.results import find_runs, run_config, seed_of
from torchrl_coach.teachers.simulated import SimulatedTeacher


def rounded_labels(cfg) -> bool:
    """Whether the run's batch update labelled with ``round(H)``."""
    return cfg.get("human_model_feedback", "continuous") == "rounded"


def episode_pairs(run: Path, episodes: int) -> tuple[torch.Tensor, ...]:
    """``(H, h, oracle's action)`` at every step of ``episodes`` episodes of the run's final
    policy (``H`` is NaN without a human model)."""
    policy, human_model, _ = load_policy(run)
    cfg = run_config(run)
    rounded = rounded_labels(cfg)
    seed = seed_of(run)
    env = make_base_env(cfg, seed=10_000 + seed)
    # the oracle's signs at P_h = 1, without the run's teacher noise, also for a person-like run
    teacher = SimulatedTeacher(
        make_oracle(
            cfg.env.name,
            strategy=cfg.env.get("strategy"),
            oracle_action=str(cfg.teacher.get("oracle_action", "raw")),
        ),
        alpha=1.0,
        tau=0.0,
        epsilon=float(cfg.teacher.epsilon),
    )
    predicted, given, expert = [], [], []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            td: TensorDictBase = env.reset()
            teacher.reset()
            for _ in range(env.max_episode_steps):
                td = policy(td)
                given.append(teacher(td))
                expert.append(teacher.oracle.action(td))
                if human_model is None:
                    predicted.append(torch.full_like(given[-1], torch.nan))
                else:
                    H = human_model(td.clone())["predicted_feedback"]
                    predicted.append(rounded_feedback(H) if rounded else H)
                td = env.step(td)
                if bool(td["next", "done"].any()):
                    break
                td = step_mdp(td)
    return torch.stack(predicted), torch.stack(given), torch.stack(expert).to(given[0])


def stored_zero_share(folder: Path) -> float | None:
    """The share of ``h = 0`` entries in the filled rows of the run state's buffers."""
    path = folder / "checkpoint.pt"
    if not path.is_file():
        return None
    payload, _ = load_checkpoint(path)  # tensors and plain values only
    buffer = payload["updater"]["buffer"]
    feedback = buffer["storage"]["feedback"]  # (seeds, K, action dims)
    filled = [feedback[i, :n] for i, n in enumerate(buffer["len"])]
    return float(sum((f == 0).sum() for f in filled) / sum(f.numel() for f in filled))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (many-seeds or single)")
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    for folder in args.runs:
        seeds = find_runs([folder])
        if not seeds:
            parser.error(f"no run folders under {folder}")
        H, h, expert = (
            torch.cat(x) for x in zip(*(episode_pairs(r, args.episodes) for r in seeds))
        )
        corrected = h != 0
        along = (H * h)[corrected]
        cfg = run_config(seeds[0])
        text = (
            f"{folder} ({cfg.env.name}, {cfg.method.name}, {len(seeds)} seeds, "
            f"{H.shape[0]} steps): corrected dims {corrected.float().mean():.2f} "
            f"(saturated {(expert.abs() > 1).float().mean():.2f})"
        )
        if not H.isnan().any():
            name = "round(H)" if rounded_labels(cfg) else "H"
            text += (
                f", {name} . h {along.mean():.2f}, wrong sign {(along < 0).float().mean():.2f}, "
                f"|{name}| where h = 0 {H[~corrected].abs().mean():.2f}"
            )
        zeros = stored_zero_share(folder)
        if zeros is not None:
            text += f", h = 0 stored {zeros:.2f}"
        print(text)


if __name__ == "__main__":
    main()
