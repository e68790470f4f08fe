"""``CoachUpdater.step`` on its hot path against the same updates through the general path.

Records the first steps of a BD-COACH (or D-COACH) training on plate-slide,
then replays them, in alternating chunks, through two updaters built alike:

* hot path (what the recipes run): the networks called on tensors, Adam's
  step by :class:`~torchrl_coach.adam_step.FusedAdamStep`, corrections written
  by the buffer's writer and mini-batches drawn by its sampler;
* general path: every update through the loss modules' tensordict
  ``forward``, ``torch.optim.Adam.step``, ``buffer.add`` and ``buffer.sample``.

Both make the same updates bit for bit (``tests/test_updater.py``); the script
checks that the two end with equal policies, and prints the time per step
of each and their ratio. Without the env between updates the caches stay
warmer than in a training loop, so the absolute numbers are lower than
``bench_training_loop.py``'s.

    python benchmarks/bench_updater.py --steps 3000
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from torchrl_coach.experiment import TrainingSteps, build_run
from torchrl_coach.updater import CoachUpdater

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")


class _TorchAdam:
    """torch.optim's own zero_grad/step, in place of FusedAdamStep."""

    def __init__(self, optimizer: torch.optim.Optimizer) -> None:
        self.optimizer = optimizer

    def zero_grad(self) -> None:
        self.optimizer.zero_grad(set_to_none=True)

    def step(self) -> None:
        self.optimizer.step()


def make_updater(method: str, seed: int, general: bool) -> CoachUpdater:
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[f"method={method}", "env=plate_slide", f"seed={seed}", "progress=false"],
        )
    updater = build_run(cfg).updater
    if general:
        updater._fast = False
        updater._plain_buffer = False
        updater._adam_steps = {k: _TorchAdam(a.optimizer) for k, a in updater._adam_steps.items()}
    return updater


def record(method: str, seed: int, steps: int) -> list:
    """The transitions of a training's first ``steps`` steps (collector loop)."""
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[f"method={method}", "env=plate_slide", f"seed={seed}", "progress=false"],
        )
    run = build_run(cfg)
    training = TrainingSteps(run, steps)
    transitions = [data.clone() for data, _ in training]
    training.shutdown()
    return transitions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--method", default="bd_coach", choices=["bd_coach", "d_coach"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(1)
    transitions = record(args.method, args.seed, args.steps)
    updaters = {
        "hot path": make_updater(args.method, args.seed, general=False),
        "general path": make_updater(args.method, args.seed, general=True),
    }
    spent = dict.fromkeys(updaters, 0.0)
    # one generator state per updater: both draw the same mini-batches
    rng = dict.fromkeys(updaters, torch.get_rng_state())
    for start in range(0, len(transitions), args.chunk):
        chunk = transitions[start : start + args.chunk]
        for name, updater in updaters.items():
            torch.set_rng_state(rng[name])
            begin = time.perf_counter()
            for transition in chunk:
                updater.step(transition)
            spent[name] += time.perf_counter() - begin
            rng[name] = torch.get_rng_state()
    hot, general = updaters.values()
    same = all(
        torch.equal(a, b)
        for a, b in zip(hot.policy.state_dict().values(), general.policy.state_dict().values())
    )
    print(f"{args.steps} recorded steps of {args.method} on plate-slide, seed {args.seed}")
    print(f"  updates: {hot.counts}; policies equal after the replay: {same}")
    for name, seconds in spent.items():
        print(f"  {name:13s}: {1e3 * seconds / len(transitions):.3f} ms/step")
    print(f"  hot / general: {spent['hot path'] / spent['general path']:.2f}")


if __name__ == "__main__":
    main()
