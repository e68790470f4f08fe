"""Steps per second of the training loop against the bare Meta-World loop.

In one run, on the same task and seed, for the feedback-heavy first steps:

1. the bare loop: Meta-World's own env stepped with its scripted policy, no
   TorchRL, no learning;
2. the full BD-COACH training loop of ``recipes/train.py`` (its collector, the
   teacher, corrections buffer, single and batch updates), (2t) the same driven by
   TorchRL's ``Collector`` (``collector=torchrl``), and (2o) the same with
   ``overlap=true``: the env steps in a child process while the updates of the
   step run (``torchrl_coach/envs/env_worker.py``);
3. the same with D-COACH, (3), (3t) and (3o);
4. for reference, Algorithm 4 written as a plain PyTorch loop with care and
   without TorchRL: Meta-World's env, the oracle teacher, the same networks and
   fused Adam, a preallocated tensor buffer. It does the same arithmetic as (2)
   on the same schedule, so (4)/(1) is about the floor of a loop that makes the
   updates and the env step one after the other: the human model's updates
   alone cost more than a bare env step.

The loops run in alternating chunks of steps, so that a machine shared
with other work slows them alike; set-up (building the run, starting the env
worker) is not timed. Prints steps/s of each, its time per step against (1),
and how the time of each recipe loop splits between ``CoachUpdater.step``
and the rest of the step (torchrl's ``timeit``).

    python benchmarks/bench_training_loop.py --steps 10000
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Iterator
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torchrl._utils import timeit

from torchrl_coach.envs.metaworld import METAWORLD_TASKS
from torchrl_coach.envs.oracle_action import ORACLE_ACTIONS, shape_oracle_action
from torchrl_coach.runs.experiment import TrainingSteps, build_run

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")


def raw_metaworld(task: str, seed: int):
    """Meta-World's own env (a new goal per episode) and the task's scripted policy."""
    import metaworld.policies as policies
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    name, policy_name = METAWORLD_TASKS[task]
    env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{name}-goal-observable"](seed=seed)
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    return env, getattr(policies, policy_name)()


def bare_loop(task: str, seed: int) -> Iterator[None]:
    """Meta-World's own env stepped with its scripted policy: one step per ``next``."""
    env, oracle = raw_metaworld(task, seed)
    obs, _ = env.reset()
    while True:
        obs, _, _, truncated, info = env.step(oracle.get_action(obs))
        if truncated or info["success"]:
            obs, _ = env.reset()
        yield


def plain_loop(task: str, seed: int, steps: int, oracle_action: str = "raw") -> Iterator[None]:
    """Algorithm 4 by hand: no TorchRL, no TensorDict; one step per ``next``."""
    import math

    from torchrl_coach.envs.metaworld import observation_from_state
    from torchrl_coach.modules.models import make_human_model, make_policy

    env, oracle = raw_metaworld(task, seed)
    torch.manual_seed(seed)
    policy, human_model = make_policy(6, 4).module, make_human_model(6, 4).module
    policy_opt = torch.optim.Adam(policy.parameters(), lr=1e-3, fused=True)
    human_opt = torch.optim.Adam(human_model.parameters(), lr=1e-3, fused=True)
    capacity, batch, b, e, epsilon = 15000, 20, 10, 0.1, 0.1
    buf_obs, buf_act, buf_h = (
        torch.zeros(capacity, 6),
        torch.zeros(capacity, 4),
        torch.zeros(capacity, 4),
    )
    size = cursor = 0
    rng = torch.Generator().manual_seed(seed)

    def fit(net, opt, x, target):
        opt.zero_grad(set_to_none=True)
        (0.5 * (net(x) - target).pow(2).mean()).backward()
        opt.step()

    state, _ = env.reset()
    for t in range(1, steps + 1):
        obs = torch.from_numpy(observation_from_state(state, "relative")).float()
        with torch.no_grad():
            action = policy(obs)
        command = shape_oracle_action(oracle.get_action(state), oracle_action)
        diff = torch.from_numpy(command).float() - action
        p_h = 0.9 * math.exp(-1.5e-5 * t)
        h = torch.sign(diff) * (diff.abs() > epsilon) * float(torch.rand(1, generator=rng) < p_h)
        state, _, _, truncated, info = env.step(action.numpy())
        corrected = bool(h.any())
        if corrected:  # single update, then append (Algorithm 4, lines 7-12)
            fit(policy, policy_opt, obs[None], (action + e * h).clamp(-1, 1)[None])
            buf_obs[cursor], buf_act[cursor], buf_h[cursor] = obs, action, h
            cursor, size = (cursor + 1) % capacity, min(size + 1, capacity)
        if (corrected or t % b == 0) and size >= batch:  # lines 13-18
            idx = torch.randint(0, size, (batch,))
            s = buf_obs[idx]
            fit(human_model, human_opt, torch.cat([s, buf_act[idx]], -1), buf_h[idx])
            with torch.no_grad():
                a = policy(s)
                label = (a + e * human_model(torch.cat([s, a], -1))).clamp(-1, 1)
            fit(policy, policy_opt, s, label)
        if truncated or info["success"]:
            state, _ = env.reset()
        yield


def training_loop(
    method: str,
    task_cfg: str,
    steps: int,
    seed: int,
    overlap: bool = False,
    oracle_action: str = "raw",
    collector: str = "lean",
) -> Iterator[None]:
    """The recipe's loop (collector or overlapped, teacher, updater): one step per ``next``."""
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        overrides = [f"method={method}", f"env={task_cfg}", f"seed={seed}", "progress=false"]
        cfg = compose("train", overrides=[*overrides, f"teacher.oracle_action={oracle_action}"])
    run = build_run(cfg)
    name = f"{method}{'_overlap' if overlap else ''}{'_torchrl' if collector != 'lean' else ''}"
    update = run.updater.step

    def timed_update(transition):
        with timeit(f"{name}: updater.step"):
            return update(transition)

    run.updater.step = timed_update
    training = TrainingSteps(run, steps, overlap=overlap, collector=collector)
    for _ in training:
        yield
    training.shutdown()
    print(f"  [{name}] {run.updater.counts}, feedback rate {run.teacher.feedback_rate:.1%}")


def measure(loops: dict[str, Iterator[None]], steps: int, chunk: int) -> dict[str, float]:
    """Seconds per step of each loop, run in alternating chunks so that all see the same load."""
    spent = dict.fromkeys(loops, 0.0)
    for loop in loops.values():  # set-up (configs, networks, env worker) is not timed
        next(loop)
    # Each loop draws its mini-batches from torch's global generator; one state per loop,
    # swapped in for its turn, gives every loop the draws it would make if it ran alone.
    # Loops of one method still drift apart here (a few corrections in 5000 steps), where
    # in fresh processes they make the same training bit for bit (tests/test_recipe.py):
    # some state they share in one process, not found, so compare their times, not counts.
    rng = dict.fromkeys(loops, torch.get_rng_state())
    for _ in range((steps - 1) // chunk):
        for name, loop in loops.items():
            torch.set_rng_state(rng[name])
            start = time.perf_counter()
            for _ in range(chunk):
                next(loop)
            spent[name] += time.perf_counter() - start
            rng[name] = torch.get_rng_state()
    for name, loop in loops.items():  # let the collectors finish and print their counts
        if name not in ("bare", "plain"):  # these two never end
            for _ in loop:
                pass
    return {name: t / ((steps - 1) // chunk * chunk) for name, t in spent.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--task", default="plate-slide")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--chunk", type=int, default=500, help="steps per turn of each loop")
    parser.add_argument(
        "--oracle-action",
        default="raw",
        choices=ORACLE_ACTIONS,
        help="the teacher's comparison (teacher.oracle_action) in the recipe and plain loops",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    task_cfg = args.task.replace("-", "_")
    print(
        f"{args.steps} steps of {args.task}, seed {args.seed}, torch threads {args.threads}, "
        f"teacher.oracle_action={args.oracle_action}"
    )
    recipe = functools.partial(
        training_loop, task_cfg=task_cfg, steps=args.steps, seed=args.seed,
        oracle_action=args.oracle_action,
    )  # fmt: skip
    loops = {
        "bare": bare_loop(args.task, args.seed),
        "bd_coach": recipe("bd_coach"),
        "d_coach": recipe("d_coach"),
        "bd_coach_torchrl": recipe("bd_coach", collector="torchrl"),
        "d_coach_torchrl": recipe("d_coach", collector="torchrl"),
        "bd_coach_overlap": recipe("bd_coach", overlap=True),
        "d_coach_overlap": recipe("d_coach", overlap=True),
        "plain": plain_loop(args.task, args.seed, args.steps, args.oracle_action),
    }
    timeit.erase()
    per_step = measure(loops, args.steps, args.chunk)
    mean_call = timeit.todict(percall=True)
    recipes = ("bd_coach", "d_coach", "bd_coach_torchrl", "d_coach_torchrl")
    for name in (*recipes, "bd_coach_overlap", "d_coach_overlap"):
        update = mean_call[f"{name}: updater.step"]
        print(
            f"  [{name}] updater.step {1e3 * update:.3f} ms/step, "
            f"rest of the step (env, teacher, policy; not hidden by the updates) "
            f"{1e3 * (per_step[name] - update):.3f} ms/step"
        )
    rows = [
        ("(1) bare Meta-World loop with oracle", "bare", ""),
        ("(2) BD-COACH, the recipe's collector", "bd_coach", ""),
        ("(2t) BD-COACH, collector=torchrl", "bd_coach_torchrl", ""),
        ("(2o) BD-COACH, overlap=true", "bd_coach_overlap", ""),
        ("(3) D-COACH, the recipe's collector", "d_coach", ""),
        ("(3t) D-COACH, collector=torchrl", "d_coach_torchrl", ""),
        ("(3o) D-COACH, overlap=true", "d_coach_overlap", ""),
        ("(4) Algorithm 4, plain PyTorch loop", "plain", "(reference)"),
    ]
    for label, name, note in rows:
        ratio = per_step[name] / per_step["bare"]
        print(
            f"{label:38s}: {1 / per_step[name]:8.1f} steps/s   time per step {ratio:5.2f}x {note}"
        )


if __name__ == "__main__":
    main()
