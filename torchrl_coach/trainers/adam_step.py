"""Torch's fused Adam kernel, called from one place, and a fused Adam's step without
its per-call bookkeeping.

:func:`fused_adam_` is the one call of the kernel behind
``torch.optim.Adam(fused=True)`` (``torch._fused_adam_``, a private op) in this
package; :class:`FusedAdamStep` and :class:`~torchrl_coach.trainers.masked_adam.MaskedAdam`
both go through it.

``Adam(fused=True).step()`` spends a fixed time per call in Python (gathering
its tensor lists, grouping them by device and dtype, profiler hooks) whatever
the network's size, and D-COACH / BD-COACH make two or three such steps at
most time steps of networks as small as the thesis'
(``benchmarks/bench_updater.py`` times both steps on both networks).
:class:`FusedAdamStep` gathers the lists once and calls the same kernel the
way ``torch.optim.adam._fused_adam`` does. Nothing of Adam's arithmetic is
rewritten: the optimizer keeps its state, its ``state_dict`` and its
hyper-parameters (read at every step), and the parameters come out the same
bit for bit (tested).
"""

from __future__ import annotations

import torch


def fused_adam_(
    params: list[torch.Tensor],
    grads: list[torch.Tensor],
    exp_avgs: list[torch.Tensor],
    exp_avg_sqs: list[torch.Tensor],
    steps: list[torch.Tensor],
    *,
    lr: float,
    beta1: float,
    beta2: float,
    eps: float,
    weight_decay: float = 0.0,
) -> None:
    """One Adam step, in place, with the kernel of ``torch.optim.Adam(fused=True)``.

    ``steps`` (one float32 count per tensor, as the fused Adam keeps them) must
    already count this step: the caller advances them, as
    ``torch.optim.adam._fused_adam`` does before calling the kernel. No amsgrad,
    no maximize, no gradient scaling.
    """
    torch._fused_adam_(
        params,
        grads,
        exp_avgs,
        exp_avg_sqs,
        [],
        steps,
        amsgrad=False,
        lr=lr,
        beta1=beta1,
        beta2=beta2,
        weight_decay=weight_decay,
        eps=eps,
        maximize=False,
        grad_scale=None,
        found_inf=None,
    )


class FusedAdamStep:
    """``zero_grad``/``step`` of a fused, single-group ``torch.optim.Adam``.

    Args:
        optimizer: a ``torch.optim.Adam(..., fused=True)`` with one parameter
            group, without ``amsgrad``, ``maximize``, ``capturable`` or
            ``differentiable``.

    The first step is the optimizer's own (it creates the moments and step
    counts); later steps reuse them. Call :meth:`reset` after
    ``optimizer.load_state_dict``, which replaces the state's tensors.

    Examples:
        >>> import torch
        >>> net = torch.nn.Linear(3, 2)
        >>> opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
        >>> from torchrl_coach.trainers.adam_step import FusedAdamStep
        >>> adam = FusedAdamStep(opt)
        >>> for _ in range(3):
        ...     adam.zero_grad()
        ...     net(torch.ones(1, 3)).sum().backward()
        ...     adam.step()
        >>> float(opt.state[net.weight]["step"])
        3.0
    """

    def __init__(self, optimizer: torch.optim.Optimizer) -> None:
        if type(optimizer) is not torch.optim.Adam or len(optimizer.param_groups) != 1:
            raise ValueError("FusedAdamStep takes a torch.optim.Adam with one parameter group.")
        group = optimizer.param_groups[0]
        unsupported = [
            name
            for name in ("amsgrad", "maximize", "capturable", "differentiable")
            if group.get(name)
        ]
        if not group.get("fused") or group.get("decoupled_weight_decay") or unsupported:
            raise ValueError(
                "FusedAdamStep needs Adam(fused=True) without amsgrad, maximize, capturable, "
                f"differentiable or decoupled weight decay; got {unsupported or 'fused=False'}."
            )
        self.optimizer = optimizer
        self.params: list[torch.Tensor] = list(group["params"])
        self._state: tuple[list[torch.Tensor], ...] | None = None

    def zero_grad(self) -> None:
        """``optimizer.zero_grad(set_to_none=True)``."""
        for p in self.params:
            p.grad = None

    def reset(self) -> None:
        """Forget the gathered state (after ``optimizer.load_state_dict``)."""
        self._state = None

    def step(self) -> None:
        grads = [p.grad for p in self.params]
        if self._state is None or any(g is None for g in grads):
            # torch creates the state, and skips parameters without a gradient
            self.optimizer.step()
            self._gather()
            return
        exp_avgs, exp_avg_sqs, steps = self._state
        group = self.optimizer.param_groups[0]
        beta1, beta2 = group["betas"]
        torch._foreach_add_(steps, 1)
        fused_adam_(
            self.params,
            grads,
            exp_avgs,
            exp_avg_sqs,
            steps,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            eps=group["eps"],
            weight_decay=group["weight_decay"],
        )

    def _gather(self) -> None:
        state = self.optimizer.state
        if not all(p in state for p in self.params):
            self._state = None
            return
        self._state = (
            [state[p]["exp_avg"] for p in self.params],
            [state[p]["exp_avg_sq"] for p in self.params],
            [state[p]["step"] for p in self.params],
        )
