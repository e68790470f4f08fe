"""The COACH / D-COACH / BD-COACH update schedule, one time step at a time.

:class:`CoachUpdater` applies Algorithm 2 (basic COACH), Algorithm 3
(D-COACH) or Algorithm 4 (BD-COACH) of the thesis exactly as written. Feed it every time step, in
order, after the step was taken and judged by the teacher; the policy that
acts at step ``t`` has then absorbed every update of the steps before ``t``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.data import RandomSampler, TensorDictReplayBuffer, TensorSpec

from torchrl_coach._loss_base import half_mean_squared_error
from torchrl_coach.adam_step import FusedAdamStep
from torchrl_coach.buffer import CORRECTION_KEYS
from torchrl_coach.corrective_loss import CorrectivePolicyLoss, corrective_target
from torchrl_coach.human_model_loss import HumanModelLoss
from torchrl_coach.models import plain_network

METHODS = ("d_coach", "bd_coach", "coach")
Method = Literal["d_coach", "bd_coach", "coach"]


def check_method(method: str) -> str:
    """``"bd-coach"``/``"BD_COACH"`` -> ``"bd_coach"``; raises on anything else."""
    name = method.lower().replace("-", "_")
    if name not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}.")
    return name


@dataclass(frozen=True)
class StepPlan:
    """The updates of one time step, in the order they are made.

    Each field is a bool, or a bool tensor with one entry per run when
    planning several independent runs at once.
    """

    single_update: Any
    batch_before_append: Any
    append: Any
    batch_update: Any


def plan_step(
    method: str, t: int, corrected: Any, buffer_len: Any, batch_size: int, b: int
) -> StepPlan:
    """Which updates Algorithm 2 (COACH), 3 (D-COACH) or 4 (BD-COACH) makes at step ``t``.

    ``corrected`` says whether ``h_t != 0`` and ``buffer_len`` is the buffer's
    size before step ``t``; both may be tensors (one entry per run), and the
    plan is then made elementwise. Batch updates need a full mini-batch in the
    buffer.
    """
    scheduled = t % b == 0
    ready_after_append = (buffer_len + corrected) >= batch_size
    if method == "coach":
        # Algorithm 2: lines 7-11, the single update only; nothing is stored or replayed.
        return StepPlan(
            single_update=corrected,
            batch_before_append=corrected & False,
            append=corrected & False,
            batch_update=corrected & False,
        )
    if method == "bd_coach":
        # Algorithm 4: lines 7-12, then lines 13-18 on a correction or every b steps.
        return StepPlan(
            single_update=corrected,
            batch_before_append=corrected & False,
            append=corrected,
            batch_update=(corrected | scheduled) & ready_after_append,
        )
    # Algorithm 3: lines 7-13 (batch update before the append), then lines 14-16.
    return StepPlan(
        single_update=corrected,
        batch_before_append=corrected & (buffer_len >= batch_size),
        append=corrected,
        batch_update=scheduled & ready_after_append,
    )


def check_update_settings(
    buffer_sampling_rate: int, policy_lr: float, human_model_lr: float
) -> None:
    """Raises ``ValueError`` on a non-positive ``b`` or learning rate."""
    if not isinstance(buffer_sampling_rate, int) or buffer_sampling_rate < 1:
        raise ValueError(
            f"buffer_sampling_rate (b) must be a positive integer, got {buffer_sampling_rate!r}."
        )
    for name, lr in (("policy_lr", policy_lr), ("human_model_lr", human_model_lr)):
        if not lr > 0:
            raise ValueError(f"{name} must be > 0, got {lr}.")


def _adam(params, lr: float) -> torch.optim.Adam:
    # The fused kernel makes one Adam step on the (512, 512) human model about
    # 4x cheaper on CPU than the default for-each implementation; at batch 20
    # the optimizer step otherwise costs more than the forward and backward.
    return torch.optim.Adam(params, lr=lr, fused=True)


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
        policy: the policy module (also the one acting in the environment).
        buffer: the corrections buffer (see :func:`~torchrl_coach.make_correction_buffer`);
            ``None`` for COACH, which keeps none.
        error_magnitude: ``e``, scalar or one value per action dimension.
        action_spec: bounds that clip the corrected actions.
        human_model: ``H(s, a)``, required for BD-COACH.
        buffer_sampling_rate: ``b``, steps between scheduled batch updates (thesis: 10).
        policy_lr, human_model_lr: Adam learning rates (thesis: 1e-3 both).
        observation_key, action_key: where ``s_t`` and ``a_t`` are in a step.
        feedback_key: where ``h_t`` is in a step (as the teacher transform
            writes it: ``("next", "feedback")``).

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
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        feedback_key: NestedKey = ("next", "feedback"),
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
        check_update_settings(buffer_sampling_rate, policy_lr, human_model_lr)
        self.policy = policy
        self.human_model = human_model if self.method == "bd_coach" else None
        self.buffer = buffer
        self._buffer_device = getattr(getattr(buffer, "storage", None), "device", None)
        self.b = buffer_sampling_rate
        self.observation_key = observation_key
        self.action_key = action_key
        self.feedback_key = feedback_key

        # functional=False: the losses call the very modules that act in the
        # environment, with no parameter swap on every update.
        self.policy_loss = CorrectivePolicyLoss(
            policy, error_magnitude=error_magnitude, action_spec=action_spec, functional=False
        )
        self.policy_optimizer = _adam(policy.parameters(), policy_lr)
        if self.human_model is not None:
            self.human_model_loss = HumanModelLoss(self.human_model, functional=False)
            self.policy_batch_loss = CorrectivePolicyLoss(
                policy,
                error_magnitude=error_magnitude,
                action_spec=action_spec,
                human_model=self.human_model,
                functional=False,
            )
            self.human_model_optimizer = _adam(self.human_model.parameters(), human_model_lr)
        else:
            self.human_model_loss = None
            self.policy_batch_loss = self.policy_loss
            self.human_model_optimizer = None

        # The hot path. Where the networks are plain TensorDictModules reading the
        # entries the buffer holds, the updates call the networks inside them on
        # tensors: each loss call through its tensordict interface (select, key
        # look-ups, an output tensordict) costs about as much again as a small
        # network's forward. The arithmetic is the losses' own (corrective_target,
        # half_mean_squared_error) and the result is the same bit for bit (tested).
        # Other modules (e.g. a TensorDictSequential) go through the losses.
        self._policy_net = plain_network(policy, ["observation"])
        self._human_model_net = None
        if self.human_model is not None:
            self._human_model_net = plain_network(self.human_model, ["observation", "action"])
        self._fast = self._policy_net is not None and (
            self.human_model is None or self._human_model_net is not None
        )

        # Corrections written by the buffer's writer, and mini-batches drawn by its sampler
        # from its storage: the same writes, draws and entries as buffer.add() and
        # buffer.sample(), without the per-call bookkeeping of a general buffer (transforms,
        # locks, prefetch, priorities, the index written into each entry), which takes twice
        # as long as the write itself and about half as long as the draw
        # (benchmarks/bench_updater.py). Only for a buffer like
        # make_correction_buffer's: uniform sampler, no transforms.
        transform = getattr(buffer, "_transform", None)
        self._plain_buffer = (
            buffer is not None
            and type(buffer.sampler) is RandomSampler
            and not (transform is not None and len(transform))
        )

        # The optimizers' steps without torch.optim's per-call bookkeeping (same kernel).
        self._adam_steps = {
            id(opt): FusedAdamStep(opt)
            for opt in (self.policy_optimizer, self.human_model_optimizer)
            if opt is not None
        }

        self.t = 0
        self.counts = {"single": 0, "human_model": 0, "policy_batch": 0, "corrections": 0}
        self._loss_sums: dict[str, torch.Tensor] = {}
        self._loss_counts: dict[str, int] = {}

    # --- the schedule ------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return self.buffer.batch_size if self.buffer is not None else 0

    def step(self, transition: TensorDictBase) -> dict[str, Any]:
        """Applies the algorithm to one time step ``t`` (``transition`` has one element)."""
        if transition.numel() != 1:
            raise ValueError(
                f"CoachUpdater.step takes one time step, got a batch of {transition.numel()}; "
                "use update() for several steps in order."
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

    def update(self, transitions: TensorDictBase) -> list[dict[str, Any]]:
        """Applies :meth:`step` to each time step of ``transitions``, in order."""
        return [self.step(tr) for tr in transitions.reshape(-1).unbind(0)]

    # --- the updates -------------------------------------------------------------------
    def _correction(self, transition: TensorDictBase) -> TensorDictBase | None:
        """``(s_t, a_t, h_t)`` as one buffer entry, or ``None`` where ``h_t = 0``."""
        h = transition.get(self.feedback_key)
        if not bool(h.any()):
            return None
        self.counts["corrections"] += 1
        values = {
            "observation": transition.get(self.observation_key),
            "action": transition.get(self.action_key),
            "feedback": h,
        }
        # Whatever the batch shape of a one-step transition ([] or [1]), store one entry.
        nb = transition.batch_dims
        # On the storage's device already: the buffer's add then skips a cast (TensorDict.to)
        # on every append.
        return TensorDict(
            {k: v.reshape(v.shape[nb:]) for k, v in values.items()},
            [],
            device=self._buffer_device,
        )

    def _optimize(self, name: str, loss: torch.Tensor, optimizer: torch.optim.Optimizer) -> None:
        adam = self._adam_steps[id(optimizer)]
        adam.zero_grad()
        loss.backward()
        adam.step()
        loss = loss.detach()
        if name in self._loss_sums:
            self._loss_sums[name] += loss
            self._loss_counts[name] += 1
        else:
            self._loss_sums[name] = loss.clone()
            self._loss_counts[name] = 1

    def _target(self, action: torch.Tensor, feedback: torch.Tensor) -> torch.Tensor:
        loss = self.policy_loss
        return corrective_target(
            action, feedback, loss.error_magnitude, loss.action_low, loss.action_high
        )

    def _single_update(self, correction: TensorDictBase) -> None:
        if self._fast:
            # the entry as a batch of one, as the loss's tensordict path sees it
            obs, action, h = (correction.get(k).unsqueeze(0) for k in CORRECTION_KEYS)
            loss = half_mean_squared_error(self._policy_net(obs), self._target(action, h))
        else:
            loss = self.policy_loss(correction.unsqueeze(0))["loss_policy"]
        self._optimize("loss_single_update", loss, self.policy_optimizer)
        self.counts["single"] += 1

    def _append(self, correction: TensorDictBase) -> None:
        # the buffer's own add until its storage exists (its first add makes it)
        if self._plain_buffer and len(self.buffer):
            self.buffer.writer.add(correction)
        else:
            self.buffer.add(correction)

    def _sample(self) -> TensorDictBase:
        if not self._plain_buffer:
            return self.buffer.sample()
        # read at each call: the buffer makes its storage when first written to
        storage = self.buffer.storage
        index, _ = self.buffer.sampler.sample(storage, self.buffer.batch_size)
        return storage.get(index)

    def _batch_update(self) -> None:
        batch = self._sample()
        if self.human_model is None:  # D-COACH: regress onto the stored clip(a + e h)
            if self._fast:
                obs, action, h = (batch.get(k) for k in CORRECTION_KEYS)
                loss = half_mean_squared_error(self._policy_net(obs), self._target(action, h))
            else:
                loss = self.policy_loss(batch)["loss_policy"]
            self._optimize("loss_batch_update", loss, self.policy_optimizer)
            self.counts["policy_batch"] += 1
            return
        if self._fast:
            obs, action, h = (batch.get(k) for k in CORRECTION_KEYS)
            loss = half_mean_squared_error(self._human_model_net(obs, action), h)
        else:
            loss = self.human_model_loss(batch)["loss_human_model"]
        self._optimize("loss_human_model", loss, self.human_model_optimizer)
        self.counts["human_model"] += 1
        # The same replayed states, labelled by the freshly updated human model.
        if self._fast:
            predicted = self._policy_net(obs)
            with torch.no_grad():  # the human model is only read here, never trained
                action = predicted.detach()
                target = self._target(action, self._human_model_net(obs, action))
            loss = half_mean_squared_error(predicted, target)
        else:
            loss = self.policy_batch_loss(batch.select(self.observation_key))["loss_policy"]
        self._optimize("loss_batch_update", loss, self.policy_optimizer)
        self.counts["policy_batch"] += 1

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
        for adam in self._adam_steps.values():  # the optimizers' state tensors are new
            adam.reset()
        self.t = int(state["t"])
        self.counts = dict(state["counts"])
