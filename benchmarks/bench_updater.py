"""``CoachUpdater.step`` on its hot path against the same updates through the general path.

Records the first steps of a BD-COACH (or D-COACH) training on plate-slide,
then replays them, in alternating chunks, through three updaters built alike:

* hot path (``CoachUpdater(fast_path=True)``, what the recipes run): the
  networks called on tensors, their gradients in closed form
  (:class:`~torchrl_coach.trainers.mlp_gradients.TanhMLPGradients`), Adam's step by
  :class:`~torchrl_coach.trainers.adam_step.FusedAdamStep`, corrections written by the
  buffer's writer and mini-batches drawn by its sampler;
* hot path with autograd: the same, the gradients by ``loss.backward()``
  (``FastPath(gradients=False)``);
* general path (``fast_path=False``): every update through the loss modules'
  tensordict ``forward``, ``torch.optim.Adam.step``, ``buffer.add`` and
  ``buffer.sample``.

All make the same updates bit for bit (``tests/test_updater.py``); the script
checks that they end with equal policies, and prints the time per step
of each and their ratios. Without the env between updates the caches stay
warmer than in a training loop, so the absolute numbers are lower than
``bench_training_loop.py``'s. Then it times, one call at a time, the pieces the
hot path replaces: Adam's step on each network (torch's for-each and fused
implementations, and FusedAdamStep), and the buffer's add and sample against
its writer's add and its sampler with its storage.

    python benchmarks/bench_updater.py --steps 3000
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from torchrl_coach.modules.models import make_human_model, make_policy
from torchrl_coach.runs.experiment import Run, TrainingSteps, build_run
from torchrl_coach.trainers.adam_step import FusedAdamStep
from torchrl_coach.trainers.updater import CoachUpdater, FastPath

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")


def make_run(method: str, seed: int) -> Run:
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[f"method={method}", "env=plate_slide", f"seed={seed}", "progress=false"],
        )
    return build_run(cfg)


def make_updater(method: str, seed: int, fast_path: bool | FastPath) -> CoachUpdater:
    """The recipe's updater, or one on the same run's networks and buffer with ``fast_path``."""
    run = make_run(method, seed)
    if fast_path is True:
        return run.updater
    recipe = run.updater
    return CoachUpdater(
        recipe.method,
        policy=run.policy,
        human_model=run.human_model,
        buffer=run.buffer,
        error_magnitude=recipe.policy_loss.error_magnitude,
        action_spec=run.env.action_spec,
        buffer_sampling_rate=recipe.b,
        policy_lr=recipe.policy_optimizer.param_groups[0]["lr"],
        human_model_lr=(
            recipe.human_model_optimizer.param_groups[0]["lr"]
            if recipe.human_model_optimizer is not None
            else 1e-3
        ),
        fast_path=False,
    )


def record(method: str, seed: int, steps: int) -> list:
    """The transitions of a training's first ``steps`` steps (collector loop)."""
    run = make_run(method, seed)
    training = TrainingSteps(run, steps)
    transitions = [data.clone() for data, _ in training]
    training.shutdown()
    return transitions


def _per_call(calls: dict, repeats: int = 2000, rounds: int = 5) -> dict[str, float]:
    """Microseconds per call of each function, timed in alternating rounds."""
    spent = dict.fromkeys(calls, 0.0)
    for _ in range(rounds):
        for name, call in calls.items():
            begin = time.perf_counter()
            for _ in range(repeats):
                call()
            spent[name] += time.perf_counter() - begin
    return {name: 1e6 * t / (repeats * rounds) for name, t in spent.items()}


def pieces(buffer) -> None:
    """The pieces the hot path replaces, one call each, with warm caches."""
    calls = {}
    for name, network, inputs in [
        ("policy", make_policy(6, 4).module, torch.randn(1, 6)),
        ("human model", make_human_model(6, 4).module, torch.randn(20, 10)),
    ]:
        optimizer = torch.optim.Adam(network.parameters(), lr=1e-3, fused=True)
        foreach = torch.optim.Adam(network.parameters(), lr=1e-3, foreach=True)
        network(inputs).pow(2).mean().backward()  # the gradients stay in place
        adam = FusedAdamStep(optimizer)
        adam.step()
        calls[f"{name}: torch.optim.Adam(foreach=True).step"] = foreach.step
        calls[f"{name}: torch.optim.Adam(fused=True).step"] = optimizer.step
        calls[f"{name}: FusedAdamStep.step"] = adam.step
    entry = buffer[0]
    timed = _per_call(
        {
            **calls,
            "buffer.add": lambda: buffer.add(entry),
            "buffer.writer.add": lambda: buffer.writer.add(entry),
            "buffer.sample": buffer.sample,
            "sampler + storage.get": lambda: buffer.storage.get(
                buffer.sampler.sample(buffer.storage, buffer.batch_size)[0]
            ),
        }
    )
    print("  one call each (a buffer of the run's corrections), us:")
    for name, us in timed.items():
        print(f"    {name:47s} {us:8.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--method", default="bd_coach", choices=["bd_coach", "d_coach"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(1)
    transitions = record(args.method, args.seed, args.steps)
    autograd = FastPath(networks=True, buffer=True, adam=True, gradients=False)
    updaters = {
        "hot path": make_updater(args.method, args.seed, fast_path=True),
        "hot, autograd": make_updater(args.method, args.seed, fast_path=autograd),
        "general path": make_updater(args.method, args.seed, fast_path=False),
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
    hot, _, general = updaters.values()
    same = all(
        torch.equal(a, b)
        for other in updaters.values()
        for a, b in zip(hot.policy.state_dict().values(), other.policy.state_dict().values())
    )
    print(f"{args.steps} recorded steps of {args.method} on plate-slide, seed {args.seed}")
    print(f"  updates: {hot.counts}; policies equal after the replay: {same}")
    for name, seconds in spent.items():
        print(f"  {name:13s}: {1e3 * seconds / len(transitions):.3f} ms/step")
    print(f"  hot / general: {spent['hot path'] / spent['general path']:.2f}")
    print(f"  hot / hot with autograd's backward: {spent['hot path'] / spent['hot, autograd']:.2f}")
    pieces(general.buffer)


if __name__ == "__main__":
    main()
