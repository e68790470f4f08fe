"""The gradient of a half squared error through a tanh MLP, without autograd's graph.

Every update of D-COACH and BD-COACH is one Adam step on
``0.5 * mean((net(x) - target)^2)`` (the corrective losses and the human model's loss),
with ``net`` a TorchRL ``MLP`` of ``Linear`` layers and ``Tanh`` activations, the last
one included (:func:`~torchrl_coach.modules.models.make_policy`,
:func:`~torchrl_coach.modules.models.make_human_model`). At the thesis' sizes (one
correction, or mini-batches of 20) autograd's bookkeeping (recording the graph, the
engine's per-node calls, a fresh gradient tensor per weight per update) is a fifth of an
update's time: one run's updates take 1.24x as long with it
(``benchmarks/bench_closed_form.py``). This module computes the same gradient in closed
form:

* forward: ``z_l = x_{l-1} W_l^T + b_l``, ``x_l = tanh(z_l)``, the activations kept;
* backward: ``g = (0.5 / n) * (2 (y - target))``, then per layer from the last
  ``g = tanh_backward(g, x_l)``, ``grad W_l = g^T x_{l-1}``, ``grad b_l = sum(g)`` over the
  rows, ``g = g W_l`` (not for the first layer, whose input is data);

with the very kernels autograd's backward formulas call for these ops
(``MulBackward0``, ``MeanBackward0``/``MeanBackward1``, ``PowBackward0``,
``TanhBackward0``, and ``AddmmBackward0`` with ``nn.Linear``'s transposed weight or
``BaddbmmBackward0`` for stacked runs), in the same order and operand layouts, so the
gradients are autograd's bit for bit (``tests/test_mlp_gradients.py`` compares them on
every layer, and ``tests/test_updater.py`` and ``tests/test_vectorized.py`` whole
trainings). Gradients and activations are written into tensors kept from one update to
the next, so an update allocates almost nothing.

Two layouts, one computation:

* :class:`TanhMLPGradients`: one network (``nn.Linear`` weights ``(out, in)``,
  ``addmm``), its gradients written into the parameters' ``.grad``;
* :class:`StackedTanhMLPGradients`: ``R`` runs of a
  :class:`~torchrl_coach.modules.stacked.StackedMLP` (weights ``(R, in, out)``,
  ``baddbmm``), one loss per run, the gradients returned in the parameters' layout.

Where a network is anything else (another activation, a norm layer, dropout), the
updates keep autograd (:meth:`TanhMLPGradients.of` returns ``None``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from torchrl_coach.modules.stacked import StackedMLP

_tanh_backward = torch.ops.aten.tanh_backward.grad_input


def is_tanh_mlp(layers: Sequence[object]) -> bool:
    """Whether ``layers`` alternate ``nn.Linear`` (with bias) and ``nn.Tanh``, a tanh last."""
    return (
        bool(layers)
        and len(layers) % 2 == 0
        and all(type(layer) is nn.Linear and layer.bias is not None for layer in layers[0::2])
        and all(type(layer) is nn.Tanh for layer in layers[1::2])
    )


class _ClosedForm:
    """The forward and backward chain, over ``stacked`` runs (``(R, rows, features)``
    tensors, ``baddbmm``) or one network (``(rows, features)``, ``addmm``)."""

    stacked: bool

    def __init__(self) -> None:
        # per input shape: the activations and the backward's two running gradients
        self._buffers: dict[tuple, tuple[list[torch.Tensor], ...]] = {}

    def _shapes(self) -> list[tuple[int, int]]:
        raise NotImplementedError

    def _buffers_for(
        self, lead: tuple[int, ...], dtype: torch.dtype
    ) -> tuple[list[torch.Tensor], ...]:
        buffers = self._buffers.get((*lead, dtype))
        if buffers is None:
            shapes = self._shapes()
            buffers = self._buffers[(*lead, dtype)] = (
                [torch.empty(*lead, out, dtype=dtype) for _, out in shapes],  # activations
                [torch.empty(*lead, out, dtype=dtype) for _, out in shapes],  # gradient at z_l
                [torch.empty(*lead, in_, dtype=dtype) for in_, _ in shapes],  # at x_{l-1}
            )
        return buffers

    @torch.no_grad()
    def _forward(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> list[torch.Tensor]:
        outputs, _, _ = self._buffers_for(tuple(x.shape[:-1]), x.dtype)
        activations = [x]
        for weight, bias, out in zip(params[0::2], params[1::2], outputs):
            if self.stacked:  # StackedMLP's call: baddbmm(bias, x, W^T)
                torch.baddbmm(bias.unsqueeze(-2), x, weight, out=out)
            else:  # nn.Linear's call on a matrix: addmm(bias, x, weight.t())
                torch.addmm(bias, x, weight.t(), out=out)
            x = torch.tanh(out, out=out)
            activations.append(x)
        return activations

    @torch.no_grad()
    def _backward(
        self,
        params: Sequence[torch.Tensor],
        activations: list[torch.Tensor],
        target: torch.Tensor,
        grads: Sequence[torch.Tensor],
    ) -> torch.Tensor:
        output = activations[-1]
        _, delta, back = self._buffers_for(tuple(output.shape[:-1]), output.dtype)
        diff = output - target
        # autograd's chain for 0.5 * diff.pow(2).mean() (per run where stacked): the
        # mean's backward spreads 0.5 / n, the square's multiplies by (2.0 * diff)
        count = diff[0].numel() if self.stacked else diff.numel()  # the mean's n
        grad = torch.full((), 0.5, dtype=diff.dtype).expand(diff.shape) / count
        grad = grad * (2.0 * diff)
        for index in range(len(params) // 2 - 1, -1, -1):
            weight, x = params[2 * index], activations[index]
            grad = _tanh_backward(grad, activations[index + 1], grad_input=delta[index])
            if self.stacked:  # BaddbmmBackward0: x^T g for W^T, g W for x
                torch.bmm(x.transpose(1, 2), grad, out=grads[2 * index])
                torch.sum(grad, 1, keepdim=True, out=grads[2 * index + 1].unsqueeze(1))
                if index:
                    grad = torch.bmm(grad, weight.transpose(1, 2), out=back[index])
            else:  # AddmmBackward0 with the column-major weight.t(): g^T x, in W's layout
                torch.mm(grad.t(), x, out=grads[2 * index])
                torch.sum(grad, 0, keepdim=True, out=grads[2 * index + 1].view(1, -1))
                if index:
                    grad = torch.mm(grad, weight, out=back[index])
        squared = diff.pow(2)
        return 0.5 * (squared.mean(dim=(1, 2)) if self.stacked else squared.mean())


class TanhMLPGradients(_ClosedForm):
    """Forward and closed-form backward of one ``Linear``/``Tanh`` MLP (see the module doc).

    Args:
        network: an ``nn.Sequential`` (e.g. TorchRL's ``MLP``) of ``nn.Linear`` layers,
            each followed by ``nn.Tanh``, in float32 or float64 on CPU. Its parameters are read at
            every call, so ``load_state_dict`` and optimizer steps act at the next one.

    Examples:
        >>> import torch
        >>> from torchrl_coach.modules.models import make_policy
        >>> from torchrl_coach.trainers.mlp_gradients import TanhMLPGradients
        >>> net = make_policy(6, 4).module
        >>> grads = TanhMLPGradients.of(net)
        >>> x, target = torch.randn(20, 6), torch.zeros(20, 4)
        >>> loss = grads.half_squared_error_backward(grads.forward(x), target)
        >>> closed_form = [p.grad.clone() for p in net.parameters()]
        >>> net.zero_grad(set_to_none=True)
        >>> (0.5 * (net(x) - target).pow(2).mean()).backward()  # autograd's
        >>> all(torch.equal(g, p.grad) for g, p in zip(closed_form, net.parameters()))
        True
    """

    stacked = False

    def __init__(self, network: nn.Module) -> None:
        if not self.supports(network):
            layers = list(network.children()) if isinstance(network, nn.Module) else network
            raise ValueError(
                "TanhMLPGradients takes a Sequential of Linear layers each followed by Tanh, "
                f"in float32 or float64 on CPU; got {layers!r}."
            )
        super().__init__()
        self.network = network
        self.layers: list[nn.Linear] = list(network.children())[0::2]

    @staticmethod
    def supports(network: object) -> bool:
        """Whether ``network`` is a ``Linear``/``Tanh`` MLP with a tanh output, in float32
        or float64 on CPU (the layouts and kernels the closed form reproduces)."""
        if not isinstance(network, nn.Sequential) or not is_tanh_mlp(list(network.children())):
            return False
        return _on_cpu_in_one_float_dtype(list(network.parameters()))

    @classmethod
    def of(cls, network: nn.Module | None) -> TanhMLPGradients | None:
        """The closed form for ``network``, or ``None`` where it does not apply."""
        return cls(network) if cls.supports(network) else None

    def _shapes(self) -> list[tuple[int, int]]:
        return [(layer.in_features, layer.out_features) for layer in self.layers]

    def _params(self) -> list[torch.Tensor]:
        return [p for layer in self.layers for p in (layer.weight, layer.bias)]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``[x, x_1, ..., y]``: the input and every layer's activation, ``y = net(x)``.

        ``x`` is ``(rows, in_features)``. The activations live in buffers of this
        batch size: valid until the next :meth:`forward` with as many rows.
        """
        return self._forward(self._params(), x)

    def half_squared_error_backward(
        self, activations: list[torch.Tensor], target: torch.Tensor
    ) -> torch.Tensor:
        """Writes the gradient of ``0.5 * mean((y - target)^2)`` into the parameters'
        ``.grad`` (replacing what they held) and returns the loss.

        ``activations`` is :meth:`forward`'s answer; ``target`` is not differentiated.
        """
        params = self._params()
        return self._backward(params, activations, target, [_grad_of(p) for p in params])


class StackedTanhMLPGradients(_ClosedForm):
    """The closed form for the ``R`` runs of a :class:`StackedMLP` of ``Linear``/``Tanh``
    layers, each run's loss and gradient its own.

    Args:
        net: the stacked networks (``net.params``: ``[W_1^T, b_1, ...]``, ``(R, ...)``).

    Examples:
        >>> import torch
        >>> from torchrl_coach.modules.models import make_policy
        >>> from torchrl_coach.modules.stacked import StackedMLP
        >>> from torchrl_coach.objectives.common import half_squared_error
        >>> from torchrl_coach.trainers.mlp_gradients import StackedTanhMLPGradients
        >>> net = StackedMLP([make_policy(6, 4) for _ in range(3)])
        >>> closed_form = StackedTanhMLPGradients.of(net)
        >>> x, target = torch.randn(3, 20, 6), torch.zeros(3, 20, 4)
        >>> loss, grads = closed_form.half_squared_error_backward(
        ...     net.params, closed_form.forward(net.params, x), target)
        >>> leaves = net.leaves(None)
        >>> want = half_squared_error(net(leaves, x), target, run_dims=1)
        >>> torch.equal(loss, want.detach())
        True
        >>> all(map(torch.equal, grads, torch.autograd.grad(want.sum(), leaves)))
        True
    """

    stacked = True

    def __init__(self, net: StackedMLP) -> None:
        if not self.supports(net):
            raise ValueError(
                "StackedTanhMLPGradients takes a StackedMLP of Linear layers each followed "
                "by Tanh, in float32 or float64 on CPU."
            )
        super().__init__()
        self.net = net
        # per number of runs: the gradients, in the parameters' layout
        self._grads: dict[int, list[torch.Tensor]] = {}

    @staticmethod
    def supports(net: object) -> bool:
        """Whether ``net`` is a :class:`StackedMLP` of a ``Linear``/``Tanh`` MLP with a tanh
        output, in float32 or float64 on CPU."""
        if not isinstance(net, StackedMLP) or not is_tanh_mlp(net.layer_modules()):
            return False
        return _on_cpu_in_one_float_dtype(net.params)

    @classmethod
    def of(cls, net: StackedMLP | None) -> StackedTanhMLPGradients | None:
        """The closed form for ``net``, or ``None`` where it does not apply."""
        return cls(net) if cls.supports(net) else None

    def _shapes(self) -> list[tuple[int, int]]:
        return [tuple(w.shape[1:]) for w in self.net.params[0::2]]

    def forward(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> list[torch.Tensor]:
        """``[x, x_1, ..., y]`` of the runs whose ``params`` are given (``net.params`` or
        their rows of some runs), ``x`` shaped ``(runs, rows, in_features)``. Valid until
        the next :meth:`forward` with the same shape of ``x``."""
        return self._forward(params, x)

    def half_squared_error_backward(
        self,
        params: Sequence[torch.Tensor],
        activations: list[torch.Tensor],
        target: torch.Tensor,
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Each run's ``0.5 * mean((y - target)^2)`` (shape ``(runs,)``) and its gradient
        for ``params``, in their layout. The gradients are valid until the next call
        with as many runs."""
        runs = params[0].shape[0]
        grads = self._grads.get(runs)
        if grads is None:
            grads = self._grads[runs] = [torch.empty_like(p) for p in params]
        loss = self._backward(params, activations, target, grads)
        return loss, grads


def _on_cpu_in_one_float_dtype(params: Sequence[torch.Tensor]) -> bool:
    # the CPU kernels are the ones checked against autograd's, in float32 and float64
    dtypes = {p.dtype for p in params}
    return (
        len(dtypes) == 1
        and dtypes <= {torch.float32, torch.float64}
        and all(p.device.type == "cpu" for p in params)
    )


def _grad_of(param: nn.Parameter) -> torch.Tensor:
    """``param.grad``, made where it is missing (e.g. after ``zero_grad(set_to_none=True)``)."""
    grad = param.grad
    if grad is None or grad.shape != param.shape:
        grad = param.grad = torch.empty_like(param, memory_format=torch.contiguous_format)
    return grad
