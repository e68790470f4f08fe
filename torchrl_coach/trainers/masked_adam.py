"""Adam on parameters stacked along a leading run dimension, stepping only chosen runs.

``torch.optim.Adam`` steps every tensor it holds; it has no way to step some
slices of a stacked tensor and leave the others alone. A zero gradient is not
"no step" (Adam's moments would still decay and the parameters still move), so
independent runs stacked in one tensor need a mask. This class keeps the
optimizer state stacked like the parameters and, at each step, hands the
slices of the chosen runs to the fused Adam kernel that
``torch.optim.Adam(fused=True)`` calls (:func:`~torchrl_coach.trainers.adam_step.fused_adam_`). Nothing of
Adam's arithmetic is rewritten here: each run gets exactly the update an
optimizer of its own would make (bit for bit, tested), and the slices of the
other runs are never written.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from torchrl_coach.trainers.adam_step import fused_adam_


class MaskedAdam:
    """Adam for ``R`` independent runs whose parameters are stacked along dim 0.

    Args:
        params: tensors shaped ``(R, ...)``; slice ``r`` belongs to run ``r``.
            They are updated in place (not autograd leaves; the caller
            computes the gradients).
        lr, betas, eps: as in :class:`torch.optim.Adam` (defaults identical).

    State per run: the first and second moments (stacked like ``params``) and
    the step count (one float32 scalar per parameter, as the fused Adam keeps it).

    Examples:
        >>> import torch
        >>> w = torch.zeros(3, 2)
        >>> opt = MaskedAdam([w], lr=0.1)
        >>> opt.step(torch.tensor([0, 2]), [torch.ones(2, 2)])
        >>> [round(x, 6) for x in w[:, 0].tolist()], opt.steps.tolist()
        ([-0.1, 0.0, -0.1], [1.0, 0.0, 1.0])
    """

    def __init__(
        self,
        params: Sequence[torch.Tensor],
        *,
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        if not params:
            raise ValueError("MaskedAdam needs at least one parameter tensor.")
        self.num_runs = int(params[0].shape[0])
        if any(p.ndim < 1 or p.shape[0] != self.num_runs for p in params):
            raise ValueError("every parameter must be stacked along a leading run dimension.")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}.")
        self.params = list(params)
        self.lr, self.betas, self.eps = float(lr), (float(betas[0]), float(betas[1])), float(eps)
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        # One step counter per (parameter, run): the fused kernel takes one per
        # tensor. float32, as torch.optim.Adam(fused=True) keeps it.
        self._steps = torch.zeros(len(self.params), self.num_runs, dtype=torch.float32)
        # Per-run views, made once: the slices the functional Adam writes into.
        self._views = (
            [p.unbind(0) for p in self.params],
            [m.unbind(0) for m in self.exp_avg],
            [v.unbind(0) for v in self.exp_avg_sq],
            [s.unbind(0) for s in self._steps.unbind(0)],
        )

    @property
    def steps(self) -> torch.Tensor:
        """Adam steps taken by each run, shape ``(R,)``."""
        return self._steps[0].clone()

    def step(
        self,
        runs: torch.Tensor | Sequence[int],
        grads: Sequence[torch.Tensor],
        *,
        stacked: bool = False,
        first: int = 0,
    ) -> None:
        """One Adam step for ``runs`` (run indices) with ``grads[j]`` shaped ``(len(runs), ...)``,
        or, with ``stacked=True``, ``(R, ...)`` (every run's; only those of ``runs`` are read),
        or the rows of runs ``first, first + 1, ...`` (those of a
        :class:`~torchrl_coach.trainers.run_shards.RunShard`).

        Runs not listed are not touched: parameters, moments and step counts
        keep their exact bits.
        """
        index = torch.as_tensor(runs, dtype=torch.long).reshape(-1)
        runs = index.tolist()
        if not runs:
            return
        if len(grads) != len(self.params):
            raise ValueError(f"expected {len(self.params)} gradients, got {len(grads)}.")
        pv, mv, vv, sv = self._views
        params, exp_avgs, exp_avg_sqs, steps, flat_grads = [], [], [], [], []
        for j, g in enumerate(grads):
            g_runs = g.unbind(0)
            for pos, r in enumerate(runs):
                params.append(pv[j][r])
                exp_avgs.append(mv[j][r])
                exp_avg_sqs.append(vv[j][r])
                steps.append(sv[j][r])
                flat_grads.append(g_runs[r - first if stacked else pos])
        # What torch.optim.adam._fused_adam does, with the step counts of all
        # the chosen runs advanced in one indexed op rather than torch's
        # _foreach_add_ over one 0-d view per (parameter, run).
        self._steps[:, index] += 1
        fused_adam_(
            params,
            flat_grads,
            exp_avgs,
            exp_avg_sqs,
            steps,
            lr=self.lr,
            beta1=self.betas[0],
            beta2=self.betas[1],
            eps=self.eps,
        )

    def state_dict(self) -> dict[str, Any]:
        return {
            "exp_avg": [m.clone() for m in self.exp_avg],
            "exp_avg_sq": [v.clone() for v in self.exp_avg_sq],
            "steps": self._steps.clone(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        # In place, so that the per-run views stay valid.
        for dst, src in zip(self.exp_avg, state["exp_avg"], strict=True):
            dst.copy_(src)
        for dst, src in zip(self.exp_avg_sq, state["exp_avg_sq"], strict=True):
            dst.copy_(src)
        self._steps.copy_(state["steps"])
