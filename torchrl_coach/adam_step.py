"""The step of a fused ``torch.optim.Adam`` without its per-call bookkeeping.

``Adam(fused=True).step()`` spends some 60-75 us per call in Python (gathering
its tensor lists, grouping them by device and dtype, profiler hooks) whatever
the network's size: more than the kernel itself for the thesis' policy, about
half the kernel's time for its human model (``benchmarks/bench_updater.py``), and
D-COACH / BD-COACH make two or three such steps at most time steps. :class:`FusedAdamStep` gathers the lists
once and calls the same kernel, ``torch._fused_adam_``, the way
``torch.optim.adam._fused_adam`` does. Nothing of Adam's arithmetic is
rewritten: the optimizer keeps its state, its ``state_dict`` and its
hyper-parameters (read at every step), and the parameters come out the same
bit for bit (tested).
"""

from __future__ import annotations

import torch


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
        >>> from torchrl_coach.adam_step import FusedAdamStep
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
        torch._fused_adam_(
            self.params,
            grads,
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            amsgrad=False,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            maximize=False,
            grad_scale=None,
            found_inf=None,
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
