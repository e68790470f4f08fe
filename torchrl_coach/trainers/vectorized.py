"""Many independent D-COACH / BD-COACH runs in one process, updated together.

A single run is small (two MLPs, mini-batches of 20): most of its time goes to
Python and framework overhead. Here ``R`` runs (one per seed) are stacked
along a leading run dimension and every update is one batched call for all
the runs that make it:

* :class:`StackedMLP`: ``R`` copies of a TorchRL ``MLP``, their parameters
  stacked with :meth:`TensorDict.from_modules`, evaluated with batched matrix
  products (the batched formulation of ``vmap`` over the runs). Weights are
  kept transposed, ``(R, in, out)``, so that their gradients come out of the
  backward pass already in the parameters' layout; with the ``(out, in)``
  layout, autograd copies every weight gradient once more.
* :class:`MaskedAdam` (``masked_adam.py``): PyTorch's fused Adam applied only
  to the runs that update at a step.
* :class:`StackedCorrectionBuffer`: one first-in-first-out corrections buffer
  per run with its own uniform sampler, whose random stream reproduces what
  the single run's global RNG draws.
* :class:`VectorizedCoachUpdater`: the schedule of
  :func:`~torchrl_coach.trainers.updater.plan_step` (elementwise over the runs) and the
  loss functions the single run's losses call (:func:`corrective_policy_loss`,
  :func:`policy_loss_from_human_model`, :func:`human_model_loss`, reduced per
  run), applied to the runs that update; the others are left exactly as they
  are, optimizer state included.

:func:`build_vectorized_run` and :func:`train_vectorized` make and train such
a stack from the training config (``python recipes/train.py num_seeds=16``).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl._utils import timeit
from torchrl.data import TensorSpec
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv, TransformedEnv
from tqdm import tqdm

from torchrl_coach.data.buffer import CORRECTION_KEYS
from torchrl_coach.data.stacked import StackedCorrectionBuffer, sampling_generator
from torchrl_coach.envs import make_env
from torchrl_coach.envs.transforms.teacher import TeacherTransform, has_feedback
from torchrl_coach.modules.models import make_human_model, make_policy
from torchrl_coach.modules.stacked import StackedMLP, StackedPolicy
from torchrl_coach.objectives.corrective import (
    CorrectivePolicyLoss,
    corrective_policy_loss,
    policy_loss_from_human_model,
)
from torchrl_coach.objectives.human_model import human_model_loss
from torchrl_coach.runs.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from torchrl_coach.runs.experiment import (
    EVAL_SEED_OFFSET,
    _error_magnitude,
    env_kwargs,
    evaluate,
    make_base_env,
    make_simulated_teacher,
    run_meta,
    validate_config,
)
from torchrl_coach.runs.interrupt import StopRequest
from torchrl_coach.runs.tracking import finish, log_metrics, make_loggers
from torchrl_coach.teachers.noise import noise_metrics
from torchrl_coach.trainers.masked_adam import MaskedAdam
from torchrl_coach.trainers.updater import (
    check_keys,
    check_method,
    check_update_settings,
    plan_step,
)


class VectorizedCoachUpdater:
    """D-COACH / BD-COACH for ``R`` independent runs, one time step of all of them at a time.

    Per run this is :class:`~torchrl_coach.trainers.updater.CoachUpdater`: the same
    schedule (:func:`~torchrl_coach.trainers.updater.plan_step`, evaluated per run), the
    same order of updates at a step (single update, D-COACH's batch update
    before the append, append, batch update), the same losses and one Adam
    step per update. Runs are stacked, never mixed: each has its own
    networks, optimizer state, buffer and sampling stream. A run that makes no
    update at a step is not touched at all.

    Args:
        method: ``"d_coach"`` or ``"bd_coach"``.
        policies: one policy per run (their initial parameters are copied).
        buffer: the runs' corrections buffers.
        error_magnitude: ``e``, scalar or one value per action dimension.
        action_spec: bounds of the corrected actions (a single run's action spec).
        human_models: one human model per run, required for BD-COACH.
        buffer_sampling_rate, policy_lr, human_model_lr, observation_key,
            action_key, feedback_key: as in ``CoachUpdater``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach import make_human_model, make_policy
        >>> from torchrl_coach.trainers.vectorized import (
        ...     StackedCorrectionBuffer, VectorizedCoachUpdater)
        >>> updater = VectorizedCoachUpdater(
        ...     "bd_coach", policies=[make_policy(6, 4) for _ in range(3)],
        ...     human_models=[make_human_model(6, 4) for _ in range(3)],
        ...     buffer=StackedCorrectionBuffer(3, 100, batch_size=1), error_magnitude=0.1)
        >>> step = TensorDict(observation=torch.randn(3, 6), action=torch.zeros(3, 4),
        ...                   batch_size=[3])
        >>> step["next", "feedback"] = torch.tensor([[1.0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]])
        >>> updater.step(step)["human_model_update"].tolist()
        [True, False, True]
    """

    def __init__(
        self,
        method: str,
        *,
        policies: Sequence[TensorDictModule],
        buffer: StackedCorrectionBuffer,
        error_magnitude: float | torch.Tensor | list[float],
        action_spec: TensorSpec | None = None,
        human_models: Sequence[TensorDictModule] | None = None,
        buffer_sampling_rate: int = 10,
        policy_lr: float = 1e-3,
        human_model_lr: float = 1e-3,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        feedback_key: NestedKey = "feedback",
    ) -> None:
        self.method = check_method(method)
        self.num_runs = len(policies)
        if self.method == "bd_coach" and (human_models is None or not human_models):
            raise ValueError("method='bd_coach' needs human_models (H(s, a), one per run).")
        if human_models is not None and len(human_models) != self.num_runs:
            raise ValueError(f"{len(human_models)} human models for {self.num_runs} policies.")
        if buffer.num_runs != self.num_runs:
            raise ValueError(f"the buffer holds {buffer.num_runs} runs, not {self.num_runs}.")
        check_update_settings(buffer_sampling_rate, policy_lr, human_model_lr)
        # The single run's loss validates e and the bounds and holds them as tensors.
        bounds = CorrectivePolicyLoss(
            policies[0], error_magnitude=error_magnitude, action_spec=action_spec, functional=False
        )
        self._bounds = {  # the keywords of the losses' functions, reduced per run
            "error_magnitude": bounds.error_magnitude,
            "low": bounds.action_low,
            "high": bounds.action_high,
            "run_dims": 1,
        }
        self.buffer = buffer
        self.b = buffer_sampling_rate
        self.observation_key, self.action_key, self.feedback_key = check_keys(
            policies[0],
            human_models[0] if self.method == "bd_coach" else None,
            observation_key=observation_key,
            action_key=action_key,
            feedback_key=feedback_key,
        )
        self._next_feedback_key = ("next", self.feedback_key)
        self.policy_net = StackedMLP(policies)
        self.policy = StackedPolicy(self.policy_net)
        self.policy_optimizer = MaskedAdam(self.policy_net.params, lr=policy_lr)
        self.human_model_net: StackedMLP | None = None
        self.human_model_optimizer: MaskedAdam | None = None
        if self.method == "bd_coach":
            self.human_model_net = StackedMLP(human_models)
            self.human_model_optimizer = MaskedAdam(self.human_model_net.params, lr=human_model_lr)
        self.t = 0
        zeros = partial(torch.zeros, self.num_runs, dtype=torch.long)
        self.counts = {k: zeros() for k in ("single", "human_model", "policy_batch", "corrections")}
        self._loss_sums: dict[str, torch.Tensor] = {}
        self._loss_counts: dict[str, torch.Tensor] = {}

    @property
    def batch_size(self) -> int:
        return self.buffer.batch_size

    # --- the schedule ------------------------------------------------------------------
    def step(self, transition: TensorDictBase) -> dict[str, torch.Tensor]:
        """Applies the algorithm to time step ``t`` of every run (``transition`` has ``R`` rows)."""
        if transition.batch_size != (self.num_runs,):
            raise ValueError(
                f"VectorizedCoachUpdater.step takes one time step of each of the {self.num_runs} "
                f"runs, got batch size {tuple(transition.batch_size)}."
            )
        self.t += 1
        feedback = transition.get(self._next_feedback_key)
        corrected = has_feedback(feedback)
        self.counts["corrections"] += corrected
        plan = plan_step(
            self.method, self.t, corrected, self.buffer.lengths(), self.batch_size, self.b
        )
        single = plan.single_update.nonzero().squeeze(-1)
        before = plan.batch_before_append.nonzero().squeeze(-1)
        append = plan.append.nonzero().squeeze(-1)
        batch = plan.batch_update.nonzero().squeeze(-1)
        correction = {
            "observation": transition.get(self.observation_key),
            "action": transition.get(self.action_key),
            "feedback": feedback,
        }
        if len(single):
            with timeit("vec/single_update"):
                self._single_update(single, {k: v[single] for k, v in correction.items()})
        if len(before):
            with timeit("vec/batch_update"):
                self._batch_update(before)
        if len(append):
            with timeit("vec/append"):
                self.buffer.add(append, {k: v[append] for k, v in correction.items()})
        if len(batch):
            with timeit("vec/batch_update"):
                self._batch_update(batch)
        return {
            "corrected": corrected,
            "single_update": plan.single_update,
            "human_model_update": plan.batch_update & (self.method == "bd_coach"),
            "policy_batch_update": plan.batch_before_append.long() + plan.batch_update.long(),
        }

    # --- the updates -------------------------------------------------------------------
    def _record(self, name: str, runs: torch.Tensor, loss: torch.Tensor) -> None:
        if name not in self._loss_sums:
            self._loss_sums[name] = torch.zeros(self.num_runs)
            self._loss_counts[name] = torch.zeros(self.num_runs, dtype=torch.long)
        self._loss_sums[name].index_add_(0, runs, loss.detach())
        self._loss_counts[name].index_add_(0, runs, torch.ones_like(runs))

    def _optimize(
        self, name: str, runs: torch.Tensor, inputs: Sequence[torch.Tensor], loss_of: Callable
    ) -> None:
        """One Adam step for ``runs`` on ``loss_of(net(inputs))`` (one loss per run), of the
        human models for ``"loss_human_model"``, else of the policies."""
        net, optimizer = (
            (self.human_model_net, self.human_model_optimizer)
            if name == "loss_human_model"
            else (self.policy_net, self.policy_optimizer)
        )
        leaves = net.leaves(runs)
        loss = loss_of(net(leaves, *inputs))
        # Runs do not share parameters: the gradient of the sum is each run's own.
        grads = torch.autograd.grad(loss.sum(), leaves)
        optimizer.step(runs, grads)
        self._record(name, runs, loss)

    def _corrective_loss(self, action: torch.Tensor, feedback: torch.Tensor) -> Callable:
        """The policy's loss onto ``clip(a + e h)``, per run."""
        return partial(corrective_policy_loss, action=action, feedback=feedback, **self._bounds)

    def _single_update(self, runs: torch.Tensor, correction: Mapping[str, torch.Tensor]) -> None:
        action, feedback = (correction[k].unsqueeze(-2) for k in ("action", "feedback"))
        obs = correction["observation"].unsqueeze(-2)
        self._optimize("loss_single_update", runs, [obs], self._corrective_loss(action, feedback))
        self.counts["single"][runs] += 1

    def _batch_update(self, runs: torch.Tensor) -> None:
        with timeit("vec/sample"):
            batch = self.buffer.sample(runs)
        obs, action, feedback = (batch[k] for k in CORRECTION_KEYS)
        if self.human_model_net is None:  # D-COACH: regress onto the stored clip(a + e h)
            loss_of = self._corrective_loss(action, feedback)
            self._optimize("loss_batch_update", runs, [obs], loss_of)
            self.counts["policy_batch"][runs] += 1
            return
        with timeit("vec/human_model_update"):
            loss_of = partial(human_model_loss, feedback=feedback, run_dims=1)
            self._optimize("loss_human_model", runs, [obs, action], loss_of)
        self.counts["human_model"][runs] += 1
        # The same replayed states, labelled by the freshly updated human models.
        net = self.human_model_net
        params = [p if len(runs) == self.num_runs else p.index_select(0, runs) for p in net.params]
        human_model = partial(net, params, obs)
        with timeit("vec/policy_batch_update"):
            loss_of = partial(policy_loss_from_human_model, human_model=human_model, **self._bounds)
            self._optimize("loss_batch_update", runs, [obs], loss_of)
        self.counts["policy_batch"][runs] += 1

    # --- reporting and checkpoints -------------------------------------------------------
    def pop_losses(self) -> dict[str, torch.Tensor]:
        """Per-run mean of each loss since the last call, ``(R,)`` (NaN: no such update)."""
        out = {
            k: v / self._loss_counts[k].clamp_min(1)
            + torch.where(self._loss_counts[k] > 0, 0.0, math.nan)
            for k, v in self._loss_sums.items()
        }
        self._loss_sums.clear()
        self._loss_counts.clear()
        return out

    def policy_module(self, run: int) -> TensorDictModule:
        """Run ``run``'s policy as a stand-alone module (evaluation, saving)."""
        return self.policy_net.module(run)

    def human_model_module(self, run: int) -> TensorDictModule | None:
        return None if self.human_model_net is None else self.human_model_net.module(run)

    def state_dict(self) -> dict[str, Any]:
        """Stacked networks, optimizers, counters and buffers of all runs."""
        state = {
            "method": self.method,
            "t": self.t,
            "counts": {k: v.clone() for k, v in self.counts.items()},
            "policy": [p.clone() for p in self.policy_net.params],
            "policy_optimizer": self.policy_optimizer.state_dict(),
            "buffer": self.buffer.state_dict(),
        }
        if self.human_model_net is not None:
            state["human_model"] = [p.clone() for p in self.human_model_net.params]
            state["human_model_optimizer"] = self.human_model_optimizer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("method") != self.method:
            raise ValueError(
                f"checkpoint is for method {state.get('method')!r}, this updater runs {self.method!r}."
            )
        # In place: the optimizers hold views of these tensors.
        for dst, src in zip(self.policy_net.params, state["policy"], strict=True):
            dst.copy_(src)
        self.policy_optimizer.load_state_dict(state["policy_optimizer"])
        if self.human_model_net is not None:
            for dst, src in zip(self.human_model_net.params, state["human_model"], strict=True):
                dst.copy_(src)
            self.human_model_optimizer.load_state_dict(state["human_model_optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        self.t = int(state["t"])
        self.counts = {k: v.clone() for k, v in state["counts"].items()}


# --- a stack of runs from the training config ------------------------------------------
@dataclass
class VectorizedRun:
    """Everything ``R`` training runs are made of; run ``r`` trains with ``seeds[r]``."""

    seeds: list[int]
    env: TransformedEnv
    eval_envs: list[EnvBase]
    teacher: Any
    updater: VectorizedCoachUpdater
    meta: dict[str, Any]

    def close(self) -> None:
        """Closes the envs, keeping this process' torch thread count.

        TorchRL's batched envs raise the thread count when they close (they
        hand their workers' threads back); on a small, busy machine two
        threads on batch-20 products run several times slower than one.
        """
        threads = torch.get_num_threads()
        self.env.close()
        torch.set_num_threads(threads)


def run_seeds(cfg: DictConfig) -> list[int]:
    """``seed, seed + 1, ..., seed + num_seeds - 1``."""
    return [int(cfg.seed) + k for k in range(int(cfg.get("num_seeds", 1)))]


def build_vectorized_run(cfg: DictConfig) -> VectorizedRun:
    """The batched env (with its teacher), stacked networks, buffers and updater.

    Run ``r`` is the single run of ``recipes/train.py seed=seeds[r]``: its env
    and eval env are seeded the same way, its networks are initialised from
    ``torch.manual_seed(seeds[r])`` as ``build_run`` does, its teacher stream
    is seeded with ``seeds[r]`` and its buffer samples from a generator left
    where the single run's global RNG is when training starts.
    """
    validate_config(cfg)
    seeds = run_seeds(cfg)
    method = check_method(cfg.method.name)
    make = [partial(make_env, cfg.env.name, seed=s, **env_kwargs(cfg)) for s in seeds]
    batched = ParallelEnv if cfg.get("batched_env", "serial") == "parallel" else SerialEnv
    base = batched(len(seeds), make)  # batched_env is checked by validate_config
    teacher = make_simulated_teacher(cfg, seeds)
    env = TransformedEnv(base, TeacherTransform(teacher))
    eval_envs = [make_base_env(cfg, s + EVAL_SEED_OFFSET) for s in seeds]
    action_spec = env.action_spec_unbatched
    observation_dim = env.observation_spec_unbatched["observation"].shape[-1]
    action_dim = action_spec.shape[-1]

    policies: list[TensorDictModule] = []
    human_models: list[TensorDictModule] = []

    def networks() -> None:  # what build_run draws from the global RNG, in its order
        policies.append(make_policy(observation_dim, action_dim, num_cells=cfg.policy_cells))
        if method == "bd_coach":
            human_models.append(
                make_human_model(observation_dim, action_dim, num_cells=cfg.human_model_cells)
            )

    generators = [sampling_generator(s, networks) for s in seeds]
    buffer = StackedCorrectionBuffer(
        len(seeds), int(cfg.buffer_size), batch_size=int(cfg.batch_size), generators=generators
    )
    updater = VectorizedCoachUpdater(
        method,
        policies=policies,
        human_models=human_models or None,
        buffer=buffer,
        error_magnitude=_error_magnitude(cfg.error_magnitude),
        action_spec=action_spec,
        buffer_sampling_rate=int(cfg.buffer_sampling_rate),
        policy_lr=float(cfg.policy_lr),
        human_model_lr=float(cfg.human_model_lr),
    )
    return VectorizedRun(
        seeds=seeds,
        env=env,
        eval_envs=eval_envs,
        teacher=teacher,
        updater=updater,
        meta=run_meta(cfg, observation_dim, action_dim),
    )


def save_run_models(run: VectorizedRun, run_dir: str | Path) -> list[Path]:
    """``<run_dir>/seed_<seed>/models.pt`` per run, loadable by ``experiment.load_policy``."""
    paths = []
    for r, seed in enumerate(run.seeds):
        payload = {"policy": run.updater.policy_module(r).state_dict()}
        human_model = run.updater.human_model_module(r)
        if human_model is not None:
            payload["human_model"] = human_model.state_dict()
        paths.append(
            save_checkpoint(Path(run_dir) / f"seed_{seed}" / "models.pt", payload, run.meta)
        )
    return paths


def _std(values: torch.Tensor) -> float:
    # Sample standard deviation across seeds; 0 for a single seed.
    return float(values.std()) if values.numel() > 1 else 0.0


class _Table:
    """A CSV file written one row at a time (flushed, so a killed run keeps its rows).

    ``resume_after=step`` continues an existing file: its rows up to ``step``
    (the resumed checkpoint) are kept, later ones (written after the last
    checkpoint by the run that died) are dropped, since they are made again.
    """

    def __init__(self, path: Path, columns: list[str], resume_after: int | None = None) -> None:
        self.columns = columns
        kept: list[list[str]] = []
        if resume_after is not None and path.is_file():
            with path.open(newline="") as f:
                rows = list(csv.reader(f))
            kept = [row for row in rows[1:] if row and int(float(row[0])) <= resume_after]
        self._file = path.open("w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(columns)
        self._writer.writerows(kept)
        self._file.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow([row.get(c, math.nan) for c in self.columns])
        self._file.flush()

    def close(self) -> None:
        self._file.close()


VECTORIZED_CHECKPOINT = "checkpoint.pt"


def restore_vectorized_state(run: VectorizedRun, run_dir: str | Path) -> tuple[int, torch.Tensor]:
    """Loads the checkpoint of :func:`train_vectorized` into ``run``: ``(step, episodes)``.

    Refuses (``CheckpointError``) a checkpoint of another task, method,
    observation, network size, number of seeds or first seed.
    """
    n = len(run.seeds)
    payload, _ = load_checkpoint(
        Path(run_dir) / VECTORIZED_CHECKPOINT, expected_meta={**run.meta, "num_seeds": n}
    )
    if list(payload["seeds"]) != run.seeds:
        raise CheckpointError(
            f"checkpoint holds seeds {list(payload['seeds'])}, this run trains {run.seeds}; "
            "refusing to resume."
        )
    run.updater.load_state_dict(payload["updater"])
    run.teacher.load_state_dict(payload["teacher"])
    return int(payload["step"]), payload["episode"].clone()


def train_vectorized(cfg: DictConfig, run_dir: str | Path) -> dict[str, Any]:
    """``recipes/train.py`` for ``num_seeds`` runs at once.

    Writes per run ``<run_dir>/seed_<seed>/`` (the single run's CSV logs and
    ``models.pt``), and ``summary.csv`` (one row per seed and evaluation) and
    ``aggregate.csv`` (mean and standard deviation across seeds per evaluation).
    """
    torch.set_num_threads(int(cfg.num_threads))
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    run = build_vectorized_run(cfg)
    updater, seeds, n = run.updater, run.seeds, len(run.seeds)
    total, interval = int(cfg.total_steps), int(cfg.eval_interval)
    done_steps, episode = 0, torch.zeros(n, dtype=torch.long)
    if cfg.get("resume"):
        # Networks, optimizers, buffers, teacher streams and counters of the last
        # evaluation; the envs start new episodes, as a resumed single run does.
        try:
            done_steps, episode = restore_vectorized_state(run, run_dir)
            if done_steps >= total:
                raise ValueError(f"the run already holds {done_steps} >= total_steps steps.")
        except Exception:
            run.close()
            raise
    else:
        OmegaConf.save(cfg, run_dir / "config.yaml")
    resume_after = done_steps if cfg.get("resume") else None
    loggers = [
        make_loggers(cfg, run_dir / f"seed_{s}", name=f"{run_dir.name}_seed{s}", seed=s)
        for s in seeds
    ]
    losses = ["loss_single_update", "loss_batch_update"]
    losses += ["loss_human_model"] if updater.method == "bd_coach" else []
    eval_keys = ["success_rate", "return", "episode_length"]
    summary = _Table(
        run_dir / "summary.csv",
        [
            "step",
            "seed",
            "episode",
            *eval_keys,
            "feedback_rate",
            "cumulative_corrections",
            "buffer_size",
            "feedback_probability",
            *losses,
            "wall_time",
        ],
        resume_after,
    )
    aggregate = _Table(
        run_dir / "aggregate.csv",
        [
            "step",
            "num_seeds",
            "success_rate_mean",
            "success_rate_std",
            "feedback_rate_mean",
            "feedback_rate_std",
            "wall_time",
        ],
        resume_after,
    )
    zeros = partial(torch.zeros, n, dtype=torch.long)
    episode_steps, episode_corrections, interval_corrections = (zeros() for _ in range(3))
    interval_steps = 0
    last = {"success_rate": float("nan")}
    start = time.perf_counter()
    pbar = tqdm(
        total=total, initial=done_steps, disable=not cfg.progress, unit="step", desc=f"{n} seeds"
    )
    td = run.env.reset()
    stop = StopRequest()  # Ctrl-C, SIGTERM: end this step, save the run there, exit
    try:
        for step in range(done_steps + 1, total + 1):
            # Run r's policy acts in env r; then each env steps (and, where its
            # episode ended, resets on its own) and the teacher judges the step.
            with timeit("vec/act"):
                td = updater.policy(td)
            with timeit("vec/env"):
                data, td = run.env.step_and_maybe_reset(td)
            with timeit("vec/update"):
                info = updater.step(data)
            corrected = info["corrected"].long()
            episode_steps += 1
            episode_corrections += corrected
            interval_corrections += corrected
            interval_steps += 1
            done = data["next", "done"].reshape(n)
            if bool(done.any()):
                success = data["next", "success"].reshape(n)
                for r in done.nonzero().squeeze(-1).tolist():
                    episode[r] += 1
                    log_metrics(
                        loggers[r],
                        {
                            "episode/feedback_rate": 100.0
                            * int(episode_corrections[r])
                            / int(episode_steps[r]),
                            "episode/success": float(success[r]),
                            "episode/length": int(episode_steps[r]),
                            "episode/index": int(episode[r]),
                        },
                        step,
                    )
                episode_steps[done] = 0
                episode_corrections[done] = 0

            if step % interval == 0 or step == total:
                with timeit("vec/eval"):
                    results = [
                        evaluate(updater.policy_module(r), run.eval_envs[r], int(cfg.eval_episodes))
                        for r in range(n)
                    ]
                mean_losses = updater.pop_losses()
                feedback_rate = 100.0 * interval_corrections.double() / interval_steps
                wall = time.perf_counter() - start
                lengths = updater.buffer.lengths()
                for r, seed in enumerate(seeds):
                    row = {
                        "step": step,
                        "seed": seed,
                        "episode": int(episode[r]),
                        **results[r],
                        "feedback_rate": float(feedback_rate[r]),
                        "cumulative_corrections": int(updater.counts["corrections"][r]),
                        "buffer_size": int(lengths[r]),
                        "feedback_probability": run.teacher.probability(),
                        **noise_metrics(run.teacher, r),  # teacher.noise's counts
                        **{k: float(v[r]) for k, v in mean_losses.items()},
                        "wall_time": wall,
                    }
                    summary.write(row)
                    metrics = {
                        f"eval/{k}": v
                        for k, v in row.items()
                        if k != "seed" and not (isinstance(v, float) and math.isnan(v))
                    }
                    log_metrics(loggers[r], metrics, step)
                success = torch.tensor(
                    [res["success_rate"] for res in results], dtype=torch.float64
                )
                aggregate.write(
                    {
                        "step": step,
                        "num_seeds": n,
                        "success_rate_mean": float(success.mean()),
                        "success_rate_std": _std(success),
                        "feedback_rate_mean": float(feedback_rate.mean()),
                        "feedback_rate_std": _std(feedback_rate),
                        "wall_time": wall,
                    }
                )
                last = {
                    "success_rate": float(success.mean()),
                    "success_rate_std": _std(success),
                    "per_seed": {s: res for s, res in zip(seeds, results)},
                }
                interval_steps = 0
                interval_corrections.zero_()
            if cfg.checkpoint and (step % interval == 0 or step == total or stop.requested):
                save_checkpoint(
                    run_dir / VECTORIZED_CHECKPOINT,
                    {
                        "updater": updater.state_dict(),
                        "teacher": run.teacher.state_dict(),
                        "step": step,
                        "episode": episode.clone(),
                        "seeds": seeds,
                    },
                    {**run.meta, "num_seeds": n},
                )
            pbar.update(1)
            if step % 50 == 0 or step == total:
                pbar.set_postfix(
                    success=f"{last['success_rate']:.0%}",
                    feedback=f"{run.teacher.feedback_rate:.0%}",
                    buffer=f"{int(updater.buffer.lengths().float().mean())}/{cfg.buffer_size}",
                    refresh=False,
                )
            if stop.requested:
                break
    finally:
        stop.restore()
        pbar.close()
        summary.close()
        aggregate.close()
        run.close()
        save_run_models(run, run_dir)
        for logger_list in loggers:
            finish(logger_list)
    if stop.requested:
        stop.exit(run_dir, step, saved=bool(cfg.checkpoint))
    return last
