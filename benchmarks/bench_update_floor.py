"""The floor of a many-seeds BD-COACH step: its update arithmetic beside the bare env loop.

    python benchmarks/bench_update_floor.py --seeds 16 --repeats 5

With ``overlap=true`` the ``N`` envs step in a worker while this process makes the
updates of the same step, so a step costs at least the larger of the two. This
script times, side by side in one run, for ``N`` stacked runs on one core:

* ``bare``: the ``N`` Meta-World envs with the teacher transform, random actions
  (``bench_seeds.py``'s bare loop);
* ``human model``: one human-model update of every run on a mini-batch of 20
  (forward, backward, Adam), with the stacked networks and ``MaskedAdam`` the
  many-seeds updater uses;
* ``of which Adam``: the Adam step alone (it reads and writes 28 bytes per
  parameter: parameter, gradient and two moments read, three written);
* ``policy``: the batch update of the policies on the labels of the updated human
  models (the labelling forward, the policy's forward, backward and Adam);
* ``single``: the single update of the policies on one correction;
* ``D-COACH batch``: D-COACH's batch update (the policies regressed onto the
  stored ``clip(a + e h)`` of a mini-batch);
* with ``--chunk C``, also ``human model in stacks of C``: the same human-model update
  of the ``N`` runs made as ``N / C`` stacked updates of ``C`` runs each, whose
  weights and gradients are a smaller working set for the caches (a route measured
  and dropped: 1.19x slower at ``N = 20``, ``C = 4`` on this project's machine);
* with ``--compile MODE``, also ``human model, compiled``: the same update with the
  forward and loss compiled by ``torch.compile(mode=MODE)`` (``default`` or
  ``max-autotune``, whose CPU GEMM templates compete with MKL); the gradients and Adam
  as before (a route measured and dropped: no faster on this project's machine).

A step where every run is corrected and makes a batch update (about 85 % of the
first 3000 steps with the thesis' teacher) costs ``human model + policy +
single`` in updates for BD-COACH, ``D-COACH batch + single`` for D-COACH. With
``overlap=true`` on a machine of ``C`` cores, a step costs at least
``(bare + updates) / C`` (all the work spread evenly) and at least the larger of
the two. Prints the medians and ranges over the repetitions, the
update time against the bare loop, and the achieved GFLOP/s and Adam GB/s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings
from collections.abc import Callable

import torch
from bench_seeds import bare, config, load

from torchrl_coach.modules.models import make_human_model, make_policy
from torchrl_coach.modules.stacked import StackedMLP
from torchrl_coach.objectives.corrective import (
    corrective_policy_loss,
    policy_loss_from_human_model,
)
from torchrl_coach.objectives.human_model import human_model_loss
from torchrl_coach.trainers.masked_adam import MaskedAdam

BATCH = 20


def per_call(fn: Callable[[], None], calls: int) -> float:
    """Seconds per call of ``fn`` (after one warm-up call)."""
    fn()
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls


def linear_flops(net: StackedMLP, rows: int) -> int:
    """Multiply-adds x 2 of one forward pass over ``rows`` rows of every run."""
    return sum(2 * rows * w.shape[-2] * w.shape[-1] for w in net.params[0::2]) * net.num_runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--calls", type=int, default=200, help="update calls per repetition")
    parser.add_argument("--env-steps", type=int, default=300, help="bare steps per repetition")
    parser.add_argument(
        "--chunk", type=int, default=0, help="also the human model in stacks of this many runs"
    )
    parser.add_argument(
        "--compile",
        choices=("default", "max-autotune"),
        help="also the human model's update with its forward and loss compiled",
    )
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    n = args.seeds
    cfg = config(f"num_seeds={n}")
    # the thesis' Meta-World observation (metaworld.observation_from_state) and action
    obs_dim, act_dim = (6 if cfg.observation == "relative" else 9), 4
    hm_cells, pol_cells = list(cfg.human_model_cells), list(cfg.policy_cells)
    hm_modules = [make_human_model(obs_dim, act_dim, num_cells=hm_cells) for _ in range(n)]
    human_models = StackedMLP(hm_modules)
    policies = StackedMLP([make_policy(obs_dim, act_dim, num_cells=pol_cells) for _ in range(n)])
    hm_adam = MaskedAdam(human_models.params, lr=1e-3)
    pol_adam = MaskedAdam(policies.params, lr=1e-3)
    runs = torch.arange(n)
    obs = torch.randn(n, BATCH, obs_dim)
    action = torch.rand(n, BATCH, act_dim) * 2 - 1
    feedback = torch.randint(-1, 2, (n, BATCH, act_dim)).float()
    bounds = {"error_magnitude": torch.tensor(0.1), "low": -1.0, "high": 1.0, "run_dims": 1}
    hm_grads = [torch.randn_like(p) for p in human_models.params]

    def human_model_update() -> None:
        leaves = human_models.leaves(None)
        loss = human_model_loss(human_models(leaves, obs, action), feedback, run_dims=1)
        grads = torch.autograd.grad(loss.sum(), leaves)
        hm_adam.step(runs, grads, stacked=True)

    if args.chunk and n % args.chunk:
        parser.error(f"--chunk {args.chunk} does not divide --seeds {n}")
    stacks = (
        [
            (StackedMLP(hm_modules[i : i + args.chunk]), slice(i, i + args.chunk))
            for i in range(0, n, args.chunk)
        ]
        if args.chunk
        else []
    )
    stack_adams = [MaskedAdam(net.params, lr=1e-3) for net, _ in stacks]

    def human_model_update_in_stacks() -> None:
        for (net, rows), adam in zip(stacks, stack_adams):
            leaves = net.leaves(None)
            out = net(leaves, obs[rows], action[rows])
            loss = human_model_loss(out, feedback[rows], run_dims=1)
            grads = torch.autograd.grad(loss.sum(), leaves)
            adam.step(torch.arange(net.num_runs), grads, stacked=True)

    def hm_loss(leaves: list[torch.Tensor]) -> torch.Tensor:
        return human_model_loss(human_models(leaves, obs, action), feedback, run_dims=1).sum()

    compiled_loss = torch.compile(hm_loss, mode=args.compile) if args.compile else None

    def human_model_update_compiled() -> None:
        leaves = human_models.leaves(None)
        grads = torch.autograd.grad(compiled_loss(leaves), leaves)
        hm_adam.step(runs, grads, stacked=True)

    if compiled_loss is not None:
        start = time.perf_counter()
        human_model_update_compiled()  # compiles
        print(f"torch.compile(mode={args.compile!r}): {time.perf_counter() - start:.1f} s")

    def adam_only() -> None:
        hm_adam.step(runs, hm_grads, stacked=True)

    def policy_update() -> None:
        def label(a: torch.Tensor) -> torch.Tensor:
            return human_models(human_models.params, obs, a)

        leaves = policies.leaves(None)
        loss = policy_loss_from_human_model(policies(leaves, obs), human_model=label, **bounds)
        grads = torch.autograd.grad(loss.sum(), leaves)
        pol_adam.step(runs, grads, stacked=True)

    def single_update() -> None:
        leaves = policies.leaves(None)
        loss = corrective_policy_loss(
            policies(leaves, obs[:, :1]), action=action[:, :1], feedback=feedback[:, :1], **bounds
        )
        grads = torch.autograd.grad(loss.sum(), leaves)
        pol_adam.step(runs, grads, stacked=True)

    def d_coach_batch_update() -> None:
        leaves = policies.leaves(None)
        loss = corrective_policy_loss(
            policies(leaves, obs), action=action, feedback=feedback, **bounds
        )
        grads = torch.autograd.grad(loss.sum(), leaves)
        pol_adam.step(runs, grads, stacked=True)

    hm_params = sum(p[0].numel() for p in human_models.params)
    # forward + backward (about 2x the forward) of the human model on the batch
    hm_flops = 3 * linear_flops(human_models, BATCH)
    print(
        f"N={n} | human model {hm_cells} ({hm_params} parameters per run) | policy {pol_cells} | "
        f"batch {BATCH} | torch threads 1 | load avg: {load()}",
        flush=True,
    )
    table: dict[str, list[float]] = {
        k: [] for k in ("bare", "human model", "of which Adam", "policy", "single", "D-COACH batch")
    }
    stacked_name = f"human model in stacks of {args.chunk}"
    for rep in range(args.repeats):
        table["bare"].append(bare(cfg, args.env_steps)[0] / args.env_steps)
        table["human model"].append(per_call(human_model_update, args.calls))
        table["of which Adam"].append(per_call(adam_only, args.calls))
        table["policy"].append(per_call(policy_update, args.calls))
        table["single"].append(per_call(single_update, args.calls))
        table["D-COACH batch"].append(per_call(d_coach_batch_update, args.calls))
        if args.chunk:
            table.setdefault(stacked_name, []).append(
                per_call(human_model_update_in_stacks, args.calls)
            )
        if compiled_loss is not None:
            table.setdefault("human model, compiled", []).append(
                per_call(human_model_update_compiled, args.calls)
            )
        line = "  ".join(f"{k} {v[-1] * 1e3:6.2f} ms" for k, v in table.items())
        print(f"rep {rep + 1}: {line}  | load avg {load()}", flush=True)

    def med(k: str) -> float:
        return statistics.median(table[k])

    cores = os.cpu_count() or 1
    print("\nmedian [min-max] ms per step of the N runs:")
    for k, v in table.items():
        print(f"  {k:15s} {med(k) * 1e3:7.2f} [{min(v) * 1e3:.2f}-{max(v) * 1e3:.2f}]")
    for method, parts in (
        ("BD-COACH", ("human model", "policy", "single")),
        ("D-COACH", ("D-COACH batch", "single")),
    ):
        updates = [sum(table[k][i] for k in parts) for i in range(args.repeats)]
        ratios = [u / b for u, b in zip(updates, table["bare"])]
        floors = [max(u, b, (u + b) / cores) / b for u, b in zip(updates, table["bare"])]
        print(
            f"{method}: updates of a corrected step {statistics.median(updates) * 1e3:.2f} ms, "
            f"{statistics.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}] x the bare "
            f"step; overlapped floor on {cores} cores {statistics.median(floors):.2f} "
            f"[{min(floors):.2f}-{max(floors):.2f}] x the bare step"
        )
    if args.chunk:
        ratios = [c / w for c, w in zip(table[stacked_name], table["human model"])]
        print(
            f"{stacked_name} / all {n} in one stack: {statistics.median(ratios):.2f} "
            f"[{min(ratios):.2f}-{max(ratios):.2f}]"
        )
    if compiled_loss is not None:
        ratios = [c / w for c, w in zip(table["human model, compiled"], table["human model"])]
        print(
            f"human model, compiled ({args.compile}) / eager: {statistics.median(ratios):.2f} "
            f"[{min(ratios):.2f}-{max(ratios):.2f}]"
        )
    hm_matmul = med("human model") - med("of which Adam")
    print(
        f"human model without Adam: {hm_flops / hm_matmul / 1e9:.0f} GFLOP/s; "
        f"Adam: {28 * hm_params * n / med('of which Adam') / 1e9:.1f} GB/s "
        f"({28 * hm_params * n / 1e6:.0f} MB per step) | load avg {load()}"
    )


if __name__ == "__main__":
    main()
