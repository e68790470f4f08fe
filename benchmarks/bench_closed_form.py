"""The updates with their gradients in closed form against autograd's, side by side.

    python benchmarks/bench_closed_form.py --seeds 1 16 --repeats 3

For each number of runs ``N`` and each method, two updaters built alike (the thesis'
networks and sizes from ``configs/train.yaml``: the policy and human model on
Meta-World's 6 observation values and 4 actions, mini-batches of 20, a buffer
already holding 200 corrections per run) take the same stream of time steps in
alternating chunks, each with its own state of the sampling generators:

* ``N = 1``: :class:`~torchrl_coach.trainers.updater.CoachUpdater`, the recipe's hot
  path (``fast_path=True``) against the same with ``FastPath(gradients=False)``
  (``loss.backward()``);
* ``N > 1``: :class:`~torchrl_coach.trainers.vectorized.VectorizedCoachUpdater` with
  ``closed_form=True`` (the default) against ``closed_form=False``.

Every step corrects every run (as the thesis' teacher corrects about 85 % of the first
3000 steps), so each step makes the single update and a batch update. The script
checks that both end with equal networks (bit for bit: the closed form runs autograd's
kernels) and prints ms per step of each, the ratio autograd / closed form per
repetition, and the median and range over the repetitions.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_coach import CoachUpdater, make_correction_buffer, make_human_model, make_policy
from torchrl_coach.data.stacked import StackedCorrectionBuffer
from torchrl_coach.trainers.updater import FastPath
from torchrl_coach.trainers.vectorized import VectorizedCoachUpdater

CONFIG = OmegaConf.load(Path(__file__).resolve().parents[1] / "configs" / "train.yaml")
OBS, ACT, FILLED = 6, 4, 200


def networks(n: int, seed: int) -> tuple[list, list]:
    torch.manual_seed(seed)
    policies = [make_policy(OBS, ACT, num_cells=list(CONFIG.policy_cells)) for _ in range(n)]
    human_models = [
        make_human_model(OBS, ACT, num_cells=list(CONFIG.human_model_cells)) for _ in range(n)
    ]
    return policies, human_models


def updater(method: str, n: int, closed_form: bool):
    policies, human_models = networks(n, seed=0)
    common = {
        "error_magnitude": 0.1,
        "buffer_sampling_rate": int(CONFIG.buffer_sampling_rate),
    }
    if n == 1:
        fast_path = True if closed_form else FastPath(True, True, True, gradients=False)
        return CoachUpdater(
            method,
            policy=policies[0],
            human_model=human_models[0],
            buffer=make_correction_buffer(15000, batch_size=int(CONFIG.batch_size)),
            fast_path=fast_path,
            **common,
        )
    generators = [torch.Generator().manual_seed(s) for s in range(n)]
    return VectorizedCoachUpdater(
        method,
        policies=policies,
        human_models=human_models,
        buffer=StackedCorrectionBuffer(
            n, 15000, batch_size=int(CONFIG.batch_size), generators=generators
        ),
        closed_form=closed_form,
        **common,
    )


def steps(n: int, count: int, seed: int) -> list[TensorDict]:
    """``count`` time steps of ``n`` runs, every run corrected (one entry each for N = 1)."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(count):
        td = TensorDict(
            observation=torch.rand(n, OBS, generator=g) * 2 - 1,
            action=torch.rand(n, ACT, generator=g) * 2 - 1,
            batch_size=[n],
        )
        sign = torch.randint(0, 2, (n, ACT), generator=g).float() * 2 - 1
        td["next", "feedback"] = sign
        out.append(td[0] if n == 1 else td)
    return out


def params_of(u) -> list[torch.Tensor]:
    if isinstance(u, CoachUpdater):
        return (
            [*u.policy.parameters(), *u.human_model.parameters()]
            if u.human_model
            else [*u.policy.parameters()]
        )
    nets = [u.policy_net] + ([u.human_model_net] if u.human_model_net is not None else [])
    return [p for net in nets for p in net.params]


def measure(method: str, n: int, count: int, chunk: int) -> tuple[float, float, bool]:
    """ms per step of (closed form, autograd) and whether they end equal."""
    pair = {"closed form": updater(method, n, True), "autograd": updater(method, n, False)}
    # CoachUpdater samples from torch's generator: each updater gets its own state of it
    rng = dict.fromkeys(pair, torch.Generator().manual_seed(3).get_state())
    for name, u in pair.items():  # a buffer holding corrections, as after the first steps
        torch.set_rng_state(rng[name])
        for td in steps(n, FILLED, seed=1):
            u.step(td)
        rng[name] = torch.get_rng_state()
    stream = steps(n, count, seed=2)
    spent = dict.fromkeys(pair, 0.0)
    for start in range(0, count, chunk):
        for name, u in pair.items():
            torch.set_rng_state(rng[name])
            begin = time.perf_counter()
            for td in stream[start : start + chunk]:
                u.step(td)
            spent[name] += time.perf_counter() - begin
            rng[name] = torch.get_rng_state()
    a, b = (params_of(u) for u in pair.values())
    equal = all(torch.equal(x, y) for x, y in zip(a, b))
    return 1e3 * spent["closed form"] / count, 1e3 * spent["autograd"] / count, equal


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 16])
    parser.add_argument("--methods", nargs="+", default=["bd_coach", "d_coach"])
    parser.add_argument("--steps", type=int, default=600, help="timed steps per repetition")
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(
        f"cores: {os.cpu_count()} | torch {torch.__version__}, 1 thread | {args.steps} steps, "
        f"every run corrected | load avg: {' '.join(f'{x:.1f}' for x in os.getloadavg())}"
    )
    for method in args.methods:
        for n in args.seeds:
            rows = [measure(method, n, args.steps, args.chunk) for _ in range(args.repeats)]
            ratios = [auto / closed for closed, auto, _ in rows]
            for rep, (closed, auto, equal) in enumerate(rows, 1):
                print(
                    f"{method} N={n:3d} rep {rep}: closed form {closed:7.3f} ms/step  "
                    f"autograd {auto:7.3f}  autograd / closed form {auto / closed:.2f}  "
                    f"equal: {equal}"
                )
            closed = [r[0] for r in rows]
            auto = [r[1] for r in rows]
            print(
                f"{method} N={n:3d}: closed form {statistics.median(closed):.3f} "
                f"[{min(closed):.3f}-{max(closed):.3f}] ms/step, autograd "
                f"{statistics.median(auto):.3f} [{min(auto):.3f}-{max(auto):.3f}], "
                f"autograd / closed form {statistics.median(ratios):.2f} "
                f"[{min(ratios):.2f}-{max(ratios):.2f}]",
                flush=True,
            )
    print(f"load avg now: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
