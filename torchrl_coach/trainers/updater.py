"""The COACH / D-COACH / BD-COACH update schedule, one time step at a time.

:class:`CoachUpdater` applies Algorithm 2 (basic COACH), Algorithm 3
(D-COACH) or Algorithm 4 (BD-COACH) of the thesis exactly as written. Feed it every time step, in
order, after the step was taken and judged by the teacher; the policy that
acts at step ``t`` has then absorbed every update of the steps before ``t``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torchrl.data import RandomSampler, TensorDictReplayBuffer, TensorSpec

from torchrl_coach import settings
from torchrl_coach.modules.models import plain_network
from torchrl_coach.objectives.common import half_squared_error
from torchrl_coach.objectives.corrective import (
    HUMAN_MODEL_FEEDBACK,
    CorrectivePolicyLoss,
    corrective_target,
    human_model_target,
)
from torchrl_coach.objectives.human_model import HumanModelLoss
from torchrl_coach.trainers.adam_step import FusedAdamStep
from torchrl_coach.trainers.mlp_gradients import TanhMLPGradients
from torchrl_coach.trainers.schedule import METHODS, Method, StepPlan, check_method, plan_step

__all__ = ["METHODS", "CoachUpdater", "FastPath", "StepPlan", "check_method", "plan_step"]


def check_update_settings(
    buffer_sampling_rate: int,
    policy_lr: float,
    human_model_lr: float,
    human_model_feedback: str = "continuous",
) -> bool:
    """Raises ``ValueError`` on a non-positive ``b`` or learning rate, or an unknown
    ``human_model_feedback``; returns whether the human model's labels are rounded."""
    settings.buffer_sampling_rate(buffer_sampling_rate)
    settings.learning_rate(policy_lr, "policy_lr")
    settings.learning_rate(human_model_lr, "human_model_lr")
    settings.choice(human_model_feedback, "human_model_feedback", HUMAN_MODEL_FEEDBACK)
    return human_model_feedback == "rounded"


def check_feedback_key(feedback_key: NestedKey) -> NestedKey:
    """The feedback key as TeacherTransform takes it: the entry under ``"next"``.

    A key that starts with ``"next"`` is refused rather than read at
    ``("next", "next", ...)``.
    """
    key = unravel_key(feedback_key)
    parts = key if isinstance(key, tuple) else (key,)
    if parts[0] == "next":
        raise ValueError(
            f"feedback_key={feedback_key!r}: name the entry under 'next', as "
            f"TeacherTransform(feedback_key=...) does (h_t is read at ('next', feedback_key)); "
            f"pass {unravel_key(parts[1:])!r}."
        )
    return key


def check_keys(
    policy: TensorDictModule,
    human_model: TensorDictModule | None,
    *,
    observation_key: NestedKey,
    action_key: NestedKey,
    feedback_key: NestedKey,
    predicted_feedback_key: NestedKey | None = None,
) -> tuple[NestedKey, NestedKey, NestedKey]:
    """``(observation_key, action_key, feedback_key)``, unravelled, once checked.

    Raises ``ValueError`` where the networks do not read and write these keys.
    A buffer entry holds ``s`` at ``observation_key`` and ``a`` at ``action_key``
    only, so the policy must read ``observation_key`` alone and the human model
    nothing else than those two. ``predicted_feedback_key=None``: not checked.
    """
    observation_key, action_key = unravel_key(observation_key), unravel_key(action_key)
    feedback_key = check_feedback_key(feedback_key)
    policy_in = [unravel_key(k) for k in policy.in_keys]
    if policy_in != [observation_key]:
        fix = (
            f"pass observation_key={policy_in[0]!r}"
            if len(policy_in) == 1
            else "let the policy read one entry (e.g. its inputs concatenated by "
            "TorchRL's CatTensors transform)"
        )
        raise ValueError(
            f"the policy reads {list(policy.in_keys)}, the corrections store s_t at "
            f"observation_key={observation_key!r} only: {fix}."
        )
    if action_key not in [unravel_key(k) for k in policy.out_keys]:
        raise ValueError(
            f"the policy writes {list(policy.out_keys)}, not action_key={action_key!r}."
        )
    if human_model is not None:
        if not {unravel_key(k) for k in human_model.in_keys} <= {observation_key, action_key}:
            raise ValueError(
                f"the human model reads {list(human_model.in_keys)}; the corrections hold "
                f"{observation_key!r} (observation_key) and {action_key!r} (action_key) only."
            )
        out_keys = [unravel_key(k) for k in human_model.out_keys]
        if predicted_feedback_key is not None and predicted_feedback_key not in out_keys:
            raise ValueError(
                f"the human model writes {list(human_model.out_keys)}, not "
                f"predicted_feedback_key={predicted_feedback_key!r}."
            )
    return observation_key, action_key, feedback_key


def _adam(params, lr: float) -> torch.optim.Adam:
    # The fused kernel: at batch 20 the default for-each implementation's step
    # costs more than the forward and backward of the human model
    # (benchmarks/bench_updater.py times both implementations).
    return torch.optim.Adam(params, lr=lr, fused=True)


class _OptimizerStep:
    """``zero_grad``/``step`` of the optimizer itself (``fast_path=False``)."""

    def __init__(self, optimizer: torch.optim.Optimizer) -> None:
        self.optimizer = optimizer

    def zero_grad(self) -> None:
        self.optimizer.zero_grad(set_to_none=True)

    def step(self) -> None:
        self.optimizer.step()

    def reset(self) -> None:
        pass  # nothing gathered


@dataclass(frozen=True)
class FastPath:
    """Which parts of :class:`CoachUpdater`'s fast path are in use.

    Attributes:
        networks: the updates call the networks inside the policy and the
            human model on tensors, with the losses' functions
            (:func:`~torchrl_coach.objectives.corrective.corrective_policy_loss`...),
            rather than the loss modules' tensordict ``forward``. Needs plain
            ``TensorDictModule`` modules reading the updater's keys.
        buffer: corrections are written by the buffer's writer and mini-batches
            drawn by its sampler from its storage, rather than ``buffer.add``
            and ``buffer.sample``. Needs a uniform ``RandomSampler`` and no
            buffer transform.
        adam: Adam's steps are :class:`~torchrl_coach.trainers.adam_step.FusedAdamStep`'s,
            rather than ``optimizer.step()``.
        gradients: the losses' gradients are computed in closed form by
            :class:`~torchrl_coach.trainers.mlp_gradients.TanhMLPGradients` (autograd's
            kernels, without its graph), rather than by ``loss.backward()``. Needs
            ``networks`` and ``Linear``/``Tanh`` MLPs (the thesis' networks).
    """

    networks: bool = False
    buffer: bool = False
    adam: bool = False
    gradients: bool = False


class CoachUpdater:
    """Algorithm 2 (COACH), 3 (D-COACH) or 4 (BD-COACH) for one time step at a time.

    At every step ``t = 1, 2, ...``, with ``h_t`` the teacher's feedback:

    * COACH: if ``h_t != 0``, the single update of the policy with
      ``(s_t, clip(a_t + e h_t))``, and nothing else (no buffer: ``buffer=None``).
    * D-COACH: if ``h_t != 0``, a single update of the policy with
      ``(s_t, clip(a_t + e h_t))``, a batch update from the buffer, then
      ``(s_t, a_t, h_t)`` is appended; if ``t mod b == 0``, a batch update.
      Batch updates regress onto the stored targets ``clip(a + e h)``.
    * BD-COACH: if ``h_t != 0``, ``(s_t, a_t, h_t)`` is appended and the
      policy gets its single update; if ``h_t != 0`` or ``t mod b == 0``, the
      human model is updated from a mini-batch of the buffer, then the policy
      is updated on the states of that mini-batch with the human model's
      labels ``clip(pi(s) + e H(s, pi(s)))``.

    Batch updates start once the buffer holds a mini-batch. Every update is
    one optimizer (Adam) step.

    Args:
        method: ``"coach"``, ``"d_coach"`` or ``"bd_coach"``.
        policy: the policy module (also the one acting in the environment),
            reading ``observation_key`` and writing ``action_key``.
        buffer: the corrections buffer (see :func:`~torchrl_coach.make_correction_buffer`);
            ``None`` for COACH, which keeps none.
        error_magnitude: ``e``, scalar or one value per action dimension.
        action_spec: bounds that clip the corrected actions.
        human_model: ``H(s, a)``, required for BD-COACH, reading
            ``observation_key`` and ``action_key`` and writing ``predicted_feedback_key``.
        buffer_sampling_rate: ``b``, steps between scheduled batch updates (thesis: 10).
        policy_lr, human_model_lr: Adam learning rates (thesis: 1e-3 both).
        human_model_feedback: BD-COACH's batch labels from ``H(s, pi(s))`` as it is
            (``"continuous"``, Algorithm 4, the default) or rounded to ``{-1, 0, 1}``
            (``"rounded"``, an ablation; see
            :func:`~torchrl_coach.objectives.corrective.policy_loss_from_human_model`).
        observation_key, action_key: where ``s_t`` and ``a_t`` are in a step.
        feedback_key: ``h_t`` is read at ``("next", feedback_key)`` of a step,
            where :class:`~torchrl_coach.TeacherTransform` with the same
            ``feedback_key`` writes it. Defaults to ``"feedback"``.
        predicted_feedback_key: where the human model writes ``H(s, a)``.
        fast_path: ``True`` (the default) makes the same updates, bit for bit
            (tested), with less per-call work wherever the pieces allow it:
            networks called on tensors, the buffer's writer and sampler, Adam
            stepped by :class:`~torchrl_coach.trainers.adam_step.FusedAdamStep` (see
            :class:`FastPath`; :attr:`fast_path` says which parts apply).
            ``False`` makes every update through the loss modules' ``forward``,
            ``buffer.add``/``buffer.sample`` and ``optimizer.step()``, as a
            loop of one's own with TorchRL's pieces would. A :class:`FastPath`
            asks for the parts whose fields are ``True`` (each where it applies),
            e.g. to time one part against the general path.

    Each buffer entry holds ``s_t`` at ``observation_key``, ``a_t`` at
    ``action_key`` and ``h_t`` at ``feedback_key``; the losses read those keys
    (their ``set_keys`` is called here).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach import (
        ...     CoachUpdater, make_correction_buffer, make_human_model, make_policy)
        >>> policy, human_model = make_policy(6, 4), make_human_model(6, 4)
        >>> updater = CoachUpdater(
        ...     "bd_coach", policy=policy, human_model=human_model,
        ...     buffer=make_correction_buffer(100, batch_size=2), error_magnitude=0.1)
        >>> step = TensorDict(observation=torch.randn(6), action=torch.zeros(4))
        >>> step["next", "feedback"] = torch.tensor([1.0, 0.0, 0.0, -1.0])
        >>> updater.step(step)
        {'corrected': True, 'single_update': True, 'human_model_update': False, 'policy_batch_update': 0}
        >>> updater.step(step)["human_model_update"]
        True
        >>> updater.fast_path
        FastPath(networks=True, buffer=True, adam=True, gradients=True)
    """

    def __init__(
        self,
        method: Method | str,
        *,
        policy: TensorDictModule,
        buffer: TensorDictReplayBuffer | None,
        error_magnitude: float | torch.Tensor | list[float],
        action_spec: TensorSpec | None = None,
        human_model: TensorDictModule | None = None,
        buffer_sampling_rate: int = 10,
        policy_lr: float = 1e-3,
        human_model_lr: float = 1e-3,
        human_model_feedback: str = "continuous",
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        feedback_key: NestedKey = "feedback",
        predicted_feedback_key: NestedKey = "predicted_feedback",
        fast_path: bool | FastPath = True,
    ) -> None:
        self.method = check_method(method)
        if self.method == "bd_coach" and human_model is None:
            raise ValueError("method='bd_coach' needs a human_model (H(s, a)).")
        if (buffer is None) != (self.method == "coach"):
            raise ValueError(
                f"method={self.method!r} "
                + (
                    "keeps no corrections buffer: pass buffer=None."
                    if buffer is not None
                    else "needs a corrections buffer."
                )
            )
        self._rounded = check_update_settings(
            buffer_sampling_rate, policy_lr, human_model_lr, human_model_feedback
        )
        self.policy = policy
        self.human_model = human_model if self.method == "bd_coach" else None
        self.buffer = buffer
        self._buffer_device = getattr(getattr(buffer, "storage", None), "device", None)
        self.b = buffer_sampling_rate
        self.predicted_feedback_key = unravel_key(predicted_feedback_key)
        # What a buffer entry holds, in this order: (s, a, h).
        self._entry_keys = check_keys(
            policy,
            self.human_model,
            observation_key=observation_key,
            action_key=action_key,
            feedback_key=feedback_key,
            predicted_feedback_key=self.predicted_feedback_key,
        )
        self.observation_key, self.action_key, self.feedback_key = self._entry_keys
        self._next_feedback_key = unravel_key(("next", self.feedback_key))

        # functional=False: the losses call the very modules that act in the
        # environment, with no parameter swap on every update.
        self.policy_loss = CorrectivePolicyLoss(
            policy, error_magnitude=error_magnitude, action_spec=action_spec, functional=False
        )
        self.policy_loss.set_keys(action=self.action_key, feedback=self.feedback_key)
        self.policy_optimizer = _adam(policy.parameters(), policy_lr)
        if self.human_model is not None:
            self.human_model_loss = HumanModelLoss(self.human_model, functional=False)
            self.human_model_loss.set_keys(
                feedback=self.feedback_key, predicted_feedback=self.predicted_feedback_key
            )
            self.policy_batch_loss = CorrectivePolicyLoss(
                policy,
                error_magnitude=error_magnitude,
                action_spec=action_spec,
                human_model=self.human_model,
                round_predicted_feedback=self._rounded,
                functional=False,
            )
            self.policy_batch_loss.set_keys(
                action=self.action_key, predicted_feedback=self.predicted_feedback_key
            )
            self.human_model_optimizer = _adam(self.human_model.parameters(), human_model_lr)
        else:
            self.human_model_loss = None
            self.policy_batch_loss = self.policy_loss
            self.human_model_optimizer = None
        loss = self.policy_loss
        self._bounds = (loss.error_magnitude, loss.action_low, loss.action_high)

        # The fast path's networks: where the modules are plain TensorDictModules
        # reading the buffer's entries, the updates call the networks inside them on
        # tensors, skipping each loss call's tensordict plumbing (select, key look-ups,
        # an output tensordict); the arithmetic is the same functions the losses call.
        # Other modules (e.g. a TensorDictSequential) go through the losses.
        self._policy_net = plain_network(policy, [self.observation_key])
        self._human_model_net = None
        if self.human_model is not None:
            self._human_model_net = plain_network(
                self.human_model, [self.observation_key, self.action_key]
            )
        networks = self._policy_net is not None and (
            self.human_model is None or self._human_model_net is not None
        )
        # The fast path's buffer: the same writes, draws and entries as buffer.add() and
        # buffer.sample(), without the per-call bookkeeping of a general buffer
        # (transforms, locks, prefetch, priorities, the index written into each entry;
        # benchmarks/bench_updater.py times both). Only for a buffer like
        # make_correction_buffer's: uniform sampler, no transforms.
        transform = getattr(buffer, "_transform", None)
        plain_buffer = (
            buffer is not None
            and type(buffer.sampler) is RandomSampler
            and not (transform is not None and len(transform))
        )
        # The fast path's gradients: for tanh MLPs (the thesis' networks), in closed form
        # into gradient tensors kept between updates, the same bits as loss.backward().
        wanted = fast_path if isinstance(fast_path, FastPath) else FastPath(*(bool(fast_path),) * 4)
        networks = wanted.networks and networks
        self._policy_grads = self._human_model_grads = None
        if wanted.gradients and networks:
            self._policy_grads = TanhMLPGradients.of(self._policy_net)
            self._human_model_grads = TanhMLPGradients.of(self._human_model_net)
        gradients = self._policy_grads is not None and (
            self.human_model is None or self._human_model_grads is not None
        )
        if not gradients:  # both networks in closed form, or neither
            self._policy_grads = self._human_model_grads = None
        self._fast_path = FastPath(
            networks=networks,
            buffer=wanted.buffer and plain_buffer,
            adam=wanted.adam,
            gradients=gradients,
        )
        # The optimizers' steps without torch.optim's per-call bookkeeping (same kernel).
        make_step = FusedAdamStep if wanted.adam else _OptimizerStep
        self._policy_step = make_step(self.policy_optimizer)
        self._human_model_step = (
            None if self.human_model_optimizer is None else make_step(self.human_model_optimizer)
        )

        self.t = 0
        self.counts = {"single": 0, "human_model": 0, "policy_batch": 0, "corrections": 0}
        self._loss_sums: dict[str, torch.Tensor] = {}
        self._loss_counts: dict[str, int] = {}

    @property
    def fast_path(self) -> FastPath:
        """Which parts of the fast path this updater uses (all off with ``fast_path=False``)."""
        return self._fast_path

    # --- the schedule ------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return self.buffer.batch_size if self.buffer is not None else 0

    def step(self, transition: TensorDictBase) -> dict[str, Any]:
        """Applies the algorithm to one time step ``t`` (``transition`` has one element)."""
        if transition.numel() != 1:
            raise ValueError(
                f"CoachUpdater.step takes one time step, got a batch of {transition.numel()}; "
                "call it once per time step, in order."
            )
        self.t += 1
        correction = self._correction(transition)
        corrected = correction is not None
        buffer_len = len(self.buffer) if self.buffer is not None else 0
        plan = plan_step(self.method, self.t, corrected, buffer_len, self.batch_size, self.b)
        # Order valid for both algorithms: BD-COACH's single update reads no
        # buffer, so appending before or after it is the same.
        if plan.single_update:
            self._single_update(correction)
        if plan.batch_before_append:
            self._batch_update()
        if plan.append:
            self._append(correction)
        if plan.batch_update:
            self._batch_update()
        return {
            "corrected": corrected,
            "single_update": bool(plan.single_update),
            "human_model_update": bool(plan.batch_update) and self.method == "bd_coach",
            "policy_batch_update": int(plan.batch_before_append) + int(plan.batch_update),
        }

    # --- the updates -------------------------------------------------------------------
    def _correction(self, transition: TensorDictBase) -> TensorDictBase | None:
        """``(s_t, a_t, h_t)`` as one buffer entry, or ``None`` where ``h_t = 0``."""
        h = transition.get(self._next_feedback_key)
        if not bool(h.any()):
            return None
        self.counts["corrections"] += 1
        values = (transition.get(self.observation_key), transition.get(self.action_key), h)
        # Whatever the batch shape of a one-step transition ([] or [1]), store one entry.
        nb = transition.batch_dims
        # On the storage's device already: the buffer's add then skips a cast (TensorDict.to)
        # on every append.
        return TensorDict(
            {k: v.reshape(v.shape[nb:]) for k, v in zip(self._entry_keys, values)},
            [],
            device=self._buffer_device,
        )

    def _optimize(
        self, name: str, loss: torch.Tensor, adam: FusedAdamStep | _OptimizerStep
    ) -> None:
        adam.zero_grad()
        loss.backward()
        adam.step()
        self._record_loss(name, loss.detach())

    def _fit(
        self,
        name: str,
        network: nn.Module,
        closed_form: TanhMLPGradients | None,
        adam: FusedAdamStep | _OptimizerStep,
        inputs: torch.Tensor,
        target_of: Callable[[torch.Tensor], torch.Tensor],
    ) -> None:
        """:meth:`_optimize` of ``0.5 * mean((y - target)^2)``, ``y = network(inputs)`` and
        ``target = target_of(y)`` (not differentiated): every update on the fast path's
        networks. The gradient in closed form where ``closed_form`` is given, else by
        autograd (the losses' functions compute the same: a target, then this error)."""
        if closed_form is None:
            predicted = network(inputs)
            loss = half_squared_error(predicted, target_of(predicted.detach()))
            self._optimize(name, loss, adam)
            return
        activations = closed_form.forward(inputs)
        loss = closed_form.half_squared_error_backward(activations, target_of(activations[-1]))
        adam.step()  # the gradients were overwritten: nothing to zero
        self._record_loss(name, loss)

    def _record_loss(self, name: str, loss: torch.Tensor) -> None:
        if name in self._loss_sums:
            self._loss_sums[name] += loss
            self._loss_counts[name] += 1
        else:
            self._loss_sums[name] = loss.clone()
            self._loss_counts[name] = 1

    def _corrective_step(self, name: str, entries: TensorDictBase, one: bool = False) -> None:
        """One Adam step of the policy onto ``clip(a + e h)`` of ``entries`` (one entry taken
        as a batch of one with ``one=True``)."""
        if not self._fast_path.networks:
            loss = self.policy_loss(entries.unsqueeze(0) if one else entries)["loss_policy"]
            self._optimize(name, loss, self._policy_step)
            return
        tensors = (entries.get(k) for k in self._entry_keys)
        obs, action, h = (t.unsqueeze(0) for t in tensors) if one else tensors
        target = corrective_target(action, h, *self._bounds)
        policy = (self._policy_net, self._policy_grads, self._policy_step)
        self._fit(name, *policy, obs, lambda _: target)

    def _single_update(self, correction: TensorDictBase) -> None:
        self._corrective_step("loss_single_update", correction, one=True)
        self.counts["single"] += 1

    def _append(self, correction: TensorDictBase) -> None:
        # the buffer's own add until its storage exists (its first add makes it)
        if self._fast_path.buffer and len(self.buffer):
            self.buffer.writer.add(correction)
        else:
            self.buffer.add(correction)

    def _sample(self) -> TensorDictBase:
        if not self._fast_path.buffer:
            return self.buffer.sample()
        # read at each call: the buffer makes its storage when first written to
        storage = self.buffer.storage
        index, _ = self.buffer.sampler.sample(storage, self.buffer.batch_size)
        return storage.get(index)

    def _batch_update(self) -> None:
        batch = self._sample()
        if self.human_model is None:  # D-COACH: regress onto the stored clip(a + e h)
            self._corrective_step("loss_batch_update", batch)
            self.counts["policy_batch"] += 1
            return
        if self._fast_path.networks:
            self._network_batch_update(batch)
        else:
            loss = self.human_model_loss(batch)["loss_human_model"]
            self._optimize("loss_human_model", loss, self._human_model_step)
            # the same replayed states, labelled by the updated human model: the states only
            loss = self.policy_batch_loss(batch.select(self.observation_key))["loss_policy"]
            self._optimize("loss_batch_update", loss, self._policy_step)
        self.counts["human_model"] += 1
        self.counts["policy_batch"] += 1

    def _network_batch_update(self, batch: TensorDictBase) -> None:
        """BD-COACH's batch update (Algorithm 4, lines 14-17) on the networks themselves:
        the human model on the mini-batch, then the policy on its states, labelled
        ``clip(pi(s) + e H(s, pi(s)))`` by the updated human model."""
        obs, action, h = (batch.get(k) for k in self._entry_keys)
        grads = self._human_model_grads
        human_model = self._human_model_net if grads is None else (lambda x: grads.forward(x)[-1])
        # torchrl's MLP concatenates its inputs (state, action) along the last dim
        hm = (self._human_model_net, grads, self._human_model_step)
        self._fit("loss_human_model", *hm, torch.cat([obs, action], -1), lambda _: h)

        def labels(predicted: torch.Tensor) -> torch.Tensor:
            return human_model_target(
                predicted,
                lambda a: human_model(torch.cat([obs, a], -1)),
                *self._bounds,
                rounded=self._rounded,
            )

        policy = (self._policy_net, self._policy_grads, self._policy_step)
        self._fit("loss_batch_update", *policy, obs, labels)

    # --- reporting and checkpoints -------------------------------------------------------
    def pop_losses(self) -> dict[str, float]:
        """Mean of each loss since the last call (and resets the means)."""
        out = {k: float(v) / self._loss_counts[k] for k, v in self._loss_sums.items()}
        self._loss_sums.clear()
        self._loss_counts.clear()
        return out

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimizers and counters (the buffer is saved on its own)."""
        state = {
            "method": self.method,
            "t": self.t,
            "counts": dict(self.counts),
            "policy": self.policy.state_dict(),
            "policy_optimizer": self.policy_optimizer.state_dict(),
        }
        if self.human_model is not None:
            state["human_model"] = self.human_model.state_dict()
            state["human_model_optimizer"] = self.human_model_optimizer.state_dict()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state.get("method") != self.method:
            raise ValueError(
                f"checkpoint is for method {state.get('method')!r}, this updater runs {self.method!r}."
            )
        self.policy.load_state_dict(state["policy"])
        self.policy_optimizer.load_state_dict(state["policy_optimizer"])
        if self.human_model is not None:
            self.human_model.load_state_dict(state["human_model"])
            self.human_model_optimizer.load_state_dict(state["human_model_optimizer"])
        for adam in (self._policy_step, self._human_model_step):
            if adam is not None:  # the optimizers' state tensors are new
                adam.reset()
        self.t = int(state["t"])
        self.counts = dict(state["counts"])
