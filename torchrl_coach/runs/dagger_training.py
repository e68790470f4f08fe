"""``recipes/train.py method=dagger``: Algorithm 1 (DAgger) run and measured as the COACH runs are.

The same networks, optimiser (Adam, ``policy_lr``), mini-batch size and evaluation
schedule (every ``eval_interval`` env steps, ``eval_episodes`` greedy episodes in the
evaluation env) as the COACH methods, and the same log names, so that the tables and
figures treat the runs alike. The expert's labels play the role of the corrections:
``eval/cumulative_corrections`` counts labels (one per visited state, so
``eval/feedback_rate`` is 100 %), also logged as ``eval/cumulative_labels`` and
``eval/labels_per_step``.

Schedule of a run of ``N`` iterations of ``T`` steps (env steps ``1 .. N T``):

* iteration ``i`` samples ``T`` steps with ``pi_i`` (lines 8, 10) from a fresh episode,
  the expert labelling every visited state (line 11); the learner ``pi_hat_i`` does not
  change during the iteration;
* after the iteration's last step ``i T``, ``D_i`` is aggregated (line 12) and
  ``pi_hat_{i+1}`` trained on ``D`` (line 13), then validated;
* an evaluation at step ``k`` evaluates the learner as it is after the updates of step
  ``k`` (as for COACH): ``pi_hat_i`` for ``(i-1) T < k < i T``, ``pi_hat_{i+1}`` at
  ``k = i T``. At ``k < T`` this is the untrained network (``pi_hat_1 = pi*`` of line 2
  is the expert itself, which the network does not yet imitate);
* line 15: each ``pi_hat_{i+1}`` runs ``dagger.validation_episodes`` greedy episodes in
  a validation env (seeded apart from the training and evaluation envs); the one with
  the highest validation success rate (ties: the shorter mean episode, i.e. the sooner
  success, then the later network)
  is returned, saved in ``models.pt`` and evaluated once more at the end
  (``returned/*``). The last network is saved in ``last_policy.pt``.

The loop itself is :func:`~torchrl_coach.trainers.dagger.run_dagger`; this module adds the
evaluations, validation and logs at the points the schedule above names.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv

from torchrl_coach.modules.models import make_policy
from torchrl_coach.runs.checkpoint import save_checkpoint
from torchrl_coach.runs.experiment import EVAL_SEED_OFFSET, base_env_factory, evaluate, run_meta
from torchrl_coach.runs.tracking import episode_metrics, finish, log_metrics, make_loggers
from torchrl_coach.trainers.dagger import (
    EXPERT_ACTED_KEY,
    BestOnValidation,
    DAggerLearner,
    ExpertLabelTransform,
    MixturePolicy,
    dagger_settings,
    make_aggregate_dataset,
    make_expert,
    run_dagger,
)

#: The validation env's seed is ``seed + VALIDATION_SEED_OFFSET``, apart from the
#: training env (``seed``) and the evaluation env (``seed + EVAL_SEED_OFFSET``).
VALIDATION_SEED_OFFSET = 2 * EVAL_SEED_OFFSET
#: The mixture's draws (expert or learner) come from ``seed + MIXTURE_SEED_OFFSET``.
MIXTURE_SEED_OFFSET = 7


def eval_steps(first: int, last: int, interval: int, total: int) -> list[int]:
    """The evaluation steps within ``first .. last``: multiples of ``interval``, and ``total``."""
    return [k for k in range(first, last + 1) if k % interval == 0 or k == total]


def train_dagger(cfg: DictConfig, run_dir: str | Path) -> dict[str, Any]:
    """Trains DAgger as configured; writes the logs, ``models.pt`` and ``last_policy.pt``."""
    settings = dagger_settings(cfg)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seed = int(cfg.seed)
    torch.manual_seed(seed)
    env = TransformedEnv(base_env_factory(cfg, seed)(), ExpertLabelTransform(make_expert(cfg)))
    eval_env = base_env_factory(cfg, seed + EVAL_SEED_OFFSET)()
    validation_env = base_env_factory(cfg, seed + VALIDATION_SEED_OFFSET)()
    observation_dim = env.observation_spec["observation"].shape[-1]
    action_dim = env.action_spec.shape[-1]
    policy = make_policy(observation_dim, action_dim, num_cells=cfg.policy_cells)
    mixture = MixturePolicy(policy, seed=seed + MIXTURE_SEED_OFFSET)
    dataset = make_aggregate_dataset(settings.total_steps, batch_size=int(cfg.batch_size))
    learner = DAggerLearner(policy, dataset, lr=float(cfg.policy_lr), epochs=settings.epochs)
    meta = run_meta(cfg, observation_dim, action_dim)
    OmegaConf.save(cfg, run_dir / "config.yaml")
    loggers = make_loggers(cfg, run_dir, name=run_dir.name)

    interval, total, T = int(cfg.eval_interval), settings.total_steps, settings.steps_per_iteration
    best = BestOnValidation()
    # episodes ended, expert actions executed; the same since the last evaluation
    state = {"episode": 0, "expert": 0, "interval_steps": 0, "interval_expert": 0}
    state["loss"] = float("nan")
    last_eval: dict[str, Any] = {"success_rate": float("nan")}
    start = time.perf_counter()

    def count(acted: torch.Tensor) -> None:
        state["interval_steps"] += acted.numel()
        for key in ("interval_expert", "expert"):
            state[key] += int(acted.sum())

    def log_eval(step: int, beta: float, learner_index: int, episodes: int) -> None:
        nonlocal last_eval
        last_eval = evaluate(policy, eval_env, int(cfg.eval_episodes))
        metrics = {
            "step": step,
            "episode": episodes,  # training episodes ended by this step
            **last_eval,
            # the expert labels every visited state: that is the teacher's effort
            "feedback_rate": 100.0,
            "cumulative_corrections": step,
            "cumulative_labels": step,
            "labels_per_step": 1.0,
            "buffer_size": len(dataset),
            "beta": beta,
            "expert_action_share": state["interval_expert"] / max(state["interval_steps"], 1),
            "cumulative_expert_actions": state["expert"],
            "learner_index": learner_index,  # i of the pi_hat_i evaluated
            "policy_updates": learner.counts["updates"],
            "loss_bc": state["loss"],
            "wall_time": time.perf_counter() - start,
        }
        log_metrics(loggers, {f"eval/{k}": v for k, v in metrics.items()}, step)
        state["interval_steps"] = state["interval_expert"] = 0

    def after_collect(i: int, beta: float, rollout: TensorDictBase) -> None:
        done_steps = (i - 1) * T
        acted = rollout.get(EXPERT_ACTED_KEY).reshape(-1)
        done = rollout["next", "done"].reshape(-1)
        success = rollout["next", "success"].reshape(-1)
        ends = done.nonzero().squeeze(-1).tolist()
        episodes_before, previous = state["episode"], -1
        for end in ends:  # the episodes that ended in the iteration
            state["episode"] += 1
            episode_acted = acted[previous + 1 : end + 1].float()
            length = end - previous
            log_metrics(
                loggers,
                {
                    # the expert labels every visited state: a feedback rate of 100 %
                    **episode_metrics(state["episode"], length, length, bool(success[end])),
                    "episode/expert_action_share": float(episode_acted.mean()),
                },
                done_steps + end + 1,
            )
            previous = end
        # evaluations before the iteration's last step see pi_hat_i, which acted there
        position = 0
        for k in eval_steps(done_steps + 1, done_steps + T - 1, interval, total):
            count(acted[position : k - done_steps])
            position = k - done_steps
            log_eval(k, beta, i, episodes_before + sum(end < position for end in ends))
        count(acted[position:])

    def after_train(i: int, beta: float, rollout: TensorDictBase, loss: float) -> None:
        state["loss"] = loss
        validation = evaluate(policy, validation_env, settings.validation_episodes)
        # not the return: episodes end at success, so a sooner success earns less of it
        score = (validation["success_rate"], -validation["episode_length"])
        best.offer(i + 1, score, policy)
        log_metrics(
            loggers,
            {
                "dagger/iteration": i,
                "dagger/beta": beta,
                "dagger/dataset_size": len(dataset),
                "dagger/expert_action_share": float(rollout.get(EXPERT_ACTED_KEY).float().mean()),
                "dagger/loss_bc": loss,
                "dagger/validation_success_rate": validation["success_rate"],
                "dagger/validation_return": validation["return"],
                "dagger/validation_episode_length": validation["episode_length"],
                "dagger/best_iteration": best.index,
            },
            i * T,
        )
        if eval_steps(i * T, i * T, interval, total):  # pi_hat_{i+1}, just trained
            log_eval(i * T, beta, i + 1, state["episode"])

    try:
        run_dagger(
            env, mixture, learner, settings, after_collect=after_collect, after_train=after_train
        )
        save_checkpoint(run_dir / "last_policy.pt", {"policy": policy.state_dict()}, meta)
        # line 15: the best pi_hat on validation is the run's policy
        policy.load_state_dict(best.state)
        returned = evaluate(policy, eval_env, int(cfg.eval_episodes))
        log_metrics(
            loggers,
            {
                "returned/iteration": best.index,
                "returned/validation_success_rate": best.score[0],
                "returned/success_rate": returned["success_rate"],
                "returned/return": returned["return"],
            },
            total,
        )
        save_checkpoint(run_dir / "models.pt", {"policy": best.state}, meta)
    finally:
        finish(loggers)
        for e in (env, eval_env, validation_env):
            e.close()
    return {**last_eval, "returned": returned, "returned_iteration": best.index}
