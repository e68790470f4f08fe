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
* :class:`StackedUpdates`: what every many-runs updater shares (one Adam step of the
  runs that update, the per-run loss means, the checkpoint); HG-DAgger's
  (:mod:`~torchrl_coach.trainers.vectorized_hg_dagger`) builds on it too.
* :class:`VectorizedCoachUpdater`: the schedule of
  :func:`~torchrl_coach.trainers.updater.plan_step` (elementwise over the runs) and the
  losses of the single run (the half squared error onto :func:`corrective_target`, onto
  :func:`human_model_target`, or onto the stored ``h`` for the human model, reduced per
  run; their gradients in closed form by
  :class:`~torchrl_coach.trainers.mlp_gradients.StackedTanhMLPGradients`, autograd's
  bits, where the networks are tanh MLPs), applied to the runs that update; the others
  are left exactly as they are, optimizer state included.

:func:`~torchrl_coach.runs.many_seeds.build_vectorized_run` makes such a stack
from the training config, and ``recipes/train.py num_seeds=16`` trains it.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from contextlib import nullcontext
from functools import partial
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl._utils import timeit
from torchrl.data import TensorSpec

from torchrl_coach.data.buffer import CORRECTION_KEYS
from torchrl_coach.data.stacked import StackedCorrectionBuffer
from torchrl_coach.envs.transforms.teacher import has_feedback
from torchrl_coach.modules.stacked import StackedMLP, StackedPolicy
from torchrl_coach.objectives.common import half_squared_error
from torchrl_coach.objectives.corrective import (
    CorrectivePolicyLoss,
    corrective_target,
    human_model_target,
)
from torchrl_coach.trainers.masked_adam import MaskedAdam
from torchrl_coach.trainers.mlp_gradients import StackedTanhMLPGradients
from torchrl_coach.trainers.run_shards import RunShard, ShardThreads, split_runs
from torchrl_coach.trainers.updater import (
    check_keys,
    check_method,
    check_update_settings,
    plan_step,
)


class StackedUpdates:
    """What every many-runs updater does with its stacked networks, whatever its losses.

    One Adam step for the runs that update at a step (:meth:`_optimize`), the per-run
    loss means that :meth:`pop_losses` reports, and the stand-alone modules of one run.
    :class:`VectorizedCoachUpdater` (D-COACH, BD-COACH) and
    :class:`~torchrl_coach.trainers.vectorized_hg_dagger.VectorizedHGDAggerUpdater`
    build on it; a subclass sets the attributes annotated here (the human model's
    ``None`` without one) and counts ``t`` and ``counts`` as it steps.
    """

    method: str
    t: int
    counts: dict[str, torch.Tensor]
    buffer: StackedCorrectionBuffer
    policy_net: StackedMLP
    policy_optimizer: MaskedAdam
    human_model_net: StackedMLP | None
    human_model_optimizer: MaskedAdam | None

    def __init__(self, num_runs: int, *, closed_form: bool = True) -> None:
        self.num_runs = num_runs
        self.closed_form = closed_form
        self._whole = RunShard(0, num_runs, closed_form)  # every run, the default
        self._loss_sums: dict[str, torch.Tensor] = {}
        self._loss_counts: dict[str, torch.Tensor] = {}
        self._record_lock = threading.Lock()  # shards in threads record into one sum

    @property
    def batch_size(self) -> int:
        return self.buffer.batch_size

    def _record(self, name: str, runs: torch.Tensor, loss: torch.Tensor) -> None:
        with self._record_lock:
            if name not in self._loss_sums:
                self._loss_sums[name] = torch.zeros(self.num_runs)
                self._loss_counts[name] = torch.zeros(self.num_runs, dtype=torch.long)
            self._loss_sums[name].index_add_(0, runs, loss.detach())
            self._loss_counts[name].index_add_(0, runs, torch.ones_like(runs))

    def _dense(self, runs: torch.Tensor, shard: RunShard | None = None) -> bool:
        """Whether an update of ``runs`` computes every run (of ``shard``, by default of
        the whole stack), the others on padding.

        Gathering the updating runs' parameters (``index_select``) copies them,
        which for the (512, 512) human models costs about as much as a forward
        pass; where at least half the runs update, computing the others on zero
        inputs and discarding their gradients is cheaper. Each run's arithmetic
        is the same either way (a batched product computes each run's matrix on
        its own), and only the runs in ``runs`` are stepped.
        """
        return 2 * len(runs) >= (shard or self._whole).size

    def _pad(
        self, runs: torch.Tensor, values: torch.Tensor, shard: RunShard | None = None
    ) -> torch.Tensor:
        """``values`` of ``runs`` at their rows of a tensor of the runs of ``shard`` (by
        default of the whole stack), zeros elsewhere."""
        shard = shard or self._whole
        if len(runs) == shard.size:
            return values
        padded = values.new_zeros((shard.size, *values.shape[1:]))
        return padded.index_copy_(0, shard.local(runs), values)

    def _optimize(
        self,
        name: str,
        net: StackedMLP,
        optimizer: MaskedAdam,
        runs: torch.Tensor,
        inputs: Sequence[torch.Tensor],
        loss_of: Callable,
        dense: bool = False,
    ) -> None:
        """One Adam step of ``net`` for ``runs`` on ``loss_of(net(inputs))`` (one loss per
        run), recorded as ``name``. ``dense``: the inputs hold every run's rows (see
        :meth:`_dense`), else those of ``runs``."""
        leaves = net.leaves(None if dense else runs)
        loss = loss_of(net(leaves, *inputs))
        # Runs do not share parameters: the gradient of the sum is each run's own.
        grads = torch.autograd.grad(loss.sum(), leaves)
        self._step_and_record(name, optimizer, runs, grads, loss, dense)

    def _step_and_record(
        self,
        name: str,
        optimizer: MaskedAdam,
        runs: torch.Tensor,
        grads: Sequence[torch.Tensor],
        loss: torch.Tensor,
        dense: bool,
        shard: RunShard | None = None,
    ) -> None:
        shard = shard or self._whole
        optimizer.step(runs, grads, stacked=dense, first=shard.first)
        if dense and len(runs) != shard.size:
            loss = loss.index_select(0, shard.local(runs))
        self._record(name, runs, loss)

    def _fit(
        self,
        name: str,
        net: StackedMLP,
        optimizer: MaskedAdam,
        runs: torch.Tensor,
        inputs: Sequence[torch.Tensor],
        target_of: Callable[[torch.Tensor], torch.Tensor],
        dense: bool = False,
        shard: RunShard | None = None,
    ) -> None:
        """:meth:`_optimize` of each run's ``0.5 * mean((y - target)^2)``, ``y = net(inputs)``
        and ``target = target_of(y)`` (not differentiated): the loss of every update of
        D-COACH and BD-COACH. Its gradient is computed in closed form
        (:class:`~torchrl_coach.trainers.mlp_gradients.StackedTanhMLPGradients`, autograd's
        bits) where ``net`` is a tanh MLP and ``closed_form`` is on, else by autograd.
        ``shard``: runs of that shard only, on its views of the parameters (``inputs`` then
        hold its runs' rows); by default of the whole stack."""
        shard = shard or self._whole
        closed_form = shard.gradients(net)
        if closed_form is None:
            if shard is not self._whole:
                raise ValueError("only tanh MLPs with closed-form gradients update in shards.")

            def loss_of(predicted: torch.Tensor) -> torch.Tensor:
                target = target_of(predicted.detach())
                return half_squared_error(predicted, target, run_dims=1)

            self._optimize(name, net, optimizer, runs, inputs, loss_of, dense)
            return
        every_run = dense or len(runs) == shard.size  # as net.leaves: no copy then
        params = shard.params(net)
        if not every_run:
            params = [p.index_select(0, shard.local(runs)) for p in params]
        x = inputs[0] if len(inputs) == 1 else torch.cat(list(inputs), -1)
        activations = closed_form.forward(params, x)
        loss, grads = closed_form.half_squared_error_backward(
            params, activations, target_of(activations[-1])
        )
        self._step_and_record(name, optimizer, runs, grads, loss, dense, shard)

    def close(self) -> None:
        """Lets go of what the updates hold beyond the runs' state (nothing here)."""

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


class VectorizedCoachUpdater(StackedUpdates):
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
        buffer_sampling_rate, policy_lr, human_model_lr, human_model_feedback,
            observation_key, action_key, feedback_key: as in ``CoachUpdater``.
        closed_form: the gradients of tanh-MLP networks in closed form (the same bits as
            autograd's, fewer calls and allocations); ``False``: by autograd.
        update_threads: the batch updates of the runs in this many contiguous shards, each
            in a thread of its own (:mod:`~torchrl_coach.trainers.run_shards`; the same
            bits as one), where the networks' gradients are in closed form; 1: in this
            thread, all runs at once.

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
        human_model_feedback: str = "continuous",
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        feedback_key: NestedKey = "feedback",
        closed_form: bool = True,
        update_threads: int = 1,
    ) -> None:
        super().__init__(len(policies), closed_form=closed_form)
        if int(update_threads) != update_threads or update_threads < 1:
            raise ValueError(f"update_threads must be an integer >= 1, got {update_threads!r}.")
        self.method = check_method(method)
        if self.method == "bd_coach" and (human_models is None or not human_models):
            raise ValueError("method='bd_coach' needs human_models (H(s, a), one per run).")
        if human_models is not None and len(human_models) != self.num_runs:
            raise ValueError(f"{len(human_models)} human models for {self.num_runs} policies.")
        if buffer.num_runs != self.num_runs:
            raise ValueError(f"the buffer holds {buffer.num_runs} runs, not {self.num_runs}.")
        self._rounded = check_update_settings(
            buffer_sampling_rate, policy_lr, human_model_lr, human_model_feedback
        )
        # The single run's loss validates e and the bounds and holds them as tensors.
        bounds = CorrectivePolicyLoss(
            policies[0], error_magnitude=error_magnitude, action_spec=action_spec, functional=False
        )
        self._bounds = (bounds.error_magnitude, bounds.action_low, bounds.action_high)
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
        nets = [n for n in (self.policy_net, self.human_model_net) if n is not None]
        shardable = closed_form and all(map(StackedTanhMLPGradients.supports, nets))
        self._shards: list[RunShard] | None = None
        if shardable and update_threads > 1 and self.num_runs > 1:
            self._shards = split_runs(self.num_runs, int(update_threads))
        self._threads = ShardThreads(1 if self._shards is None else len(self._shards))

    @property
    def update_threads(self) -> int:
        """The threads the batch updates run in (1 where the runs are not sharded)."""
        return self._threads.threads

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
                self._single_update(single, correction)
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
    def _step_networks(
        self,
        name: str,
        runs: torch.Tensor,
        inputs: Sequence[torch.Tensor],
        target_of: Callable[[torch.Tensor], torch.Tensor],
        dense: bool = False,
        shard: RunShard | None = None,
    ) -> None:
        """:meth:`_fit` of the human models for ``"loss_human_model"``, else of the
        policies."""
        if name == "loss_human_model":
            net, optimizer = self.human_model_net, self.human_model_optimizer
        else:
            net, optimizer = self.policy_net, self.policy_optimizer
        self._fit(name, net, optimizer, runs, inputs, target_of, dense, shard)

    def _corrective_target(self, action: torch.Tensor, feedback: torch.Tensor) -> Callable:
        """The policy's target ``clip(a + e h)`` (:func:`corrective_policy_loss`'s)."""
        target = corrective_target(action, feedback, *self._bounds)
        return lambda _: target

    def _single_update(self, runs: torch.Tensor, step: Mapping[str, torch.Tensor]) -> None:
        """The single update of ``runs`` on their rows of ``step`` (every run's ``s, a, h``)."""
        dense = self._dense(runs)  # dense: the other runs' rows are the padding
        obs, action, feedback = (
            (step[k] if dense else step[k][runs]).unsqueeze(-2) for k in CORRECTION_KEYS
        )
        target_of = self._corrective_target(action, feedback)
        self._step_networks("loss_single_update", runs, [obs], target_of, dense)
        self.counts["single"][runs] += 1

    def _batch_update(self, runs: torch.Tensor) -> None:
        """The batch update of ``runs``: their mini-batches drawn here, in run order, then
        each shard's updates (in threads of their own where there are several)."""
        with timeit("vec/sample"):
            batch = self.buffer.sample(runs)
        jobs = [(self._whole, runs, batch)]
        if self._shards is not None and len(runs) > 1:
            masks = [(shard, shard.holds(runs)) for shard in self._shards]
            jobs = [
                (shard, runs[mask], {k: v[mask] for k, v in batch.items()})
                for shard, mask in masks
                if mask.any()
            ]
        if len(jobs) == 1:
            self._batch_update_of(*jobs[0], timed=True)
        else:  # torchrl's timeit is not thread-safe: the shards are timed as a whole
            self._threads.map(partial(self._batch_update_of, timed=False), jobs)
        if self.human_model_net is not None:
            self.counts["human_model"][runs] += 1
        self.counts["policy_batch"][runs] += 1

    def _batch_update_of(
        self,
        shard: RunShard,
        runs: torch.Tensor,
        batch: Mapping[str, torch.Tensor],
        timed: bool = True,
    ) -> None:
        """The batch update of ``runs`` of ``shard`` on their mini-batches ``batch``."""
        dense = self._dense(runs, shard)
        obs, action, feedback = (
            self._pad(runs, batch[k], shard) if dense else batch[k] for k in CORRECTION_KEYS
        )
        if self.human_model_net is None:  # D-COACH: regress onto the stored clip(a + e h)
            target_of = self._corrective_target(action, feedback)
            self._step_networks("loss_batch_update", runs, [obs], target_of, dense, shard)
            return
        timer = timeit if timed else lambda _: nullcontext()
        with timer("vec/human_model_update"):  # human_model_loss: onto the stored h
            self._step_networks(
                "loss_human_model", runs, [obs, action], lambda _: feedback, dense, shard
            )
        # The same replayed states, labelled by the freshly updated human models
        # (policy_loss_from_human_model's target).
        params = shard.params(self.human_model_net)
        if not dense:
            params = [p.index_select(0, shard.local(runs)) for p in params]
        human_model = partial(self.human_model_net, params, obs)

        def labels(predicted: torch.Tensor) -> torch.Tensor:
            return human_model_target(predicted, human_model, *self._bounds, rounded=self._rounded)

        with timer("vec/policy_batch_update"):
            self._step_networks("loss_batch_update", runs, [obs], labels, dense, shard)

    def close(self) -> None:
        """Ends the shards' threads (a later batch update starts them again)."""
        self._threads.close()
