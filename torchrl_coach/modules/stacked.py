"""Stacked networks: ``R`` networks of one architecture evaluated in one batched call.

The many-seeds training (:mod:`torchrl_coach.trainers.vectorized`) keeps each run's
policy and human model as one stacked tensor per parameter, so that one ``baddbmm``
per layer evaluates (and differentiates) every run at once.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn

# Element-wise activations: applying them to a stacked tensor is applying them per run.
_ELEMENTWISE = (
    nn.Tanh,
    nn.ReLU,
    nn.ELU,
    nn.SELU,
    nn.SiLU,
    nn.GELU,
    nn.Sigmoid,
    nn.LeakyReLU,
    nn.Softplus,
    nn.Identity,
)


class StackedMLP:
    """``R`` TorchRL MLPs of one architecture, evaluated in one batched call.

    Args:
        modules: one :class:`~tensordict.nn.TensorDictModule` per run, each
            wrapping a TorchRL :class:`~torchrl.modules.MLP` (``Linear`` layers
            and element-wise activations, as :func:`make_policy` and
            :func:`make_human_model` build them). Their parameters are copied;
            the modules themselves are not changed.

    ``params`` holds ``[W_1^T, b_1, W_2^T, b_2, ...]``, each stacked along dim 0.
    """

    def __init__(self, modules: Sequence[TensorDictModule]) -> None:
        if not modules:
            raise ValueError("StackedMLP needs at least one module.")
        template = modules[0]
        self.in_keys = list(template.in_keys)
        self.out_keys = list(template.out_keys)
        self.num_runs = len(modules)
        self._linear_names: list[str] = []
        self._layers: list[nn.Module | int] = []  # an activation, or the index of a Linear
        for name, layer in template.module.named_children():
            if isinstance(layer, nn.Linear):
                self._layers.append(len(self._linear_names))
                self._linear_names.append(name)
            elif isinstance(layer, _ELEMENTWISE):
                self._layers.append(layer)
            else:
                raise TypeError(
                    f"StackedMLP handles Linear layers and element-wise activations, "
                    f"got {type(layer).__name__}."
                )
        stacked = TensorDict.from_modules(*(m.module for m in modules))
        params: list[torch.Tensor] = []
        for name in self._linear_names:
            params.append(stacked[name, "weight"].data.transpose(-2, -1).contiguous())
            params.append(stacked[name, "bias"].data.clone())
        self.params = params
        self._template = copy.deepcopy(template)

    def layer_modules(self) -> list[nn.Module]:
        """The layers of one run's network, in order (the template's; not the stacked
        parameters)."""
        return list(self._template.module.children())

    def leaves(self, runs: torch.Tensor | None) -> list[torch.Tensor]:
        """Autograd leaves for the parameters of ``runs`` (all runs if ``None``)."""
        if runs is None or len(runs) == self.num_runs:
            # Share the storage: no copy when every run updates.
            return [p.detach().requires_grad_() for p in self.params]
        return [p.index_select(0, runs).requires_grad_() for p in self.params]

    def __call__(self, params: Sequence[torch.Tensor], *inputs: torch.Tensor) -> torch.Tensor:
        """Outputs for inputs shaped ``(runs, batch, features)`` (concatenated, like ``MLP``)."""
        x = inputs[0] if len(inputs) == 1 else torch.cat(inputs, -1)
        for layer in self._layers:
            if isinstance(layer, int):
                weight_t, bias = params[2 * layer], params[2 * layer + 1]
                x = torch.baddbmm(bias.unsqueeze(-2), x, weight_t)
            else:
                x = layer(x)
        return x

    def linear_layout(self) -> list[torch.Tensor]:
        """``params`` with each weight stored as ``nn.Linear`` stores it: ``W`` contiguous.

        Weights come as ``(runs, out, in)``, biases as in ``params``. Passed to
        :meth:`__call__` as :meth:`select` gives them, each ``W^T`` is a transposed view
        of ``W``, the operand each run's ``nn.Linear`` hands to BLAS. For one input per
        run, ``baddbmm`` then computes on CPU what each run's ``nn.Linear`` computes, bit
        for bit, where every layer has ``in * out >= 400`` (smaller products take torch's
        own loop, whose sums are rounded in another order): the thesis' policy on
        Meta-World does (``tests/test_stacked_evaluation.py``).
        :func:`~torchrl_coach.runs.experiment.evaluate_stacked` evaluates with it.
        """
        return [
            p.transpose(-2, -1).contiguous() if i % 2 == 0 else p for i, p in enumerate(self.params)
        ]

    @staticmethod
    def select(layout: Sequence[torch.Tensor], runs: torch.Tensor | None) -> list[torch.Tensor]:
        """The parameters of ``runs`` (all if ``None``) from :meth:`linear_layout`, for
        :meth:`__call__`."""
        if runs is not None:
            layout = [p.index_select(0, runs) for p in layout]
        return [p.transpose(-2, -1) if i % 2 == 0 else p for i, p in enumerate(layout)]

    def module(self, run: int) -> TensorDictModule:
        """A stand-alone copy of run ``run``'s network (for evaluation and saving)."""
        module = copy.deepcopy(self._template)
        self.load_into(run, module)
        return module

    @torch.no_grad()
    def load_into(self, run: int, module: TensorDictModule) -> None:
        """Copies run ``run``'s parameters into ``module`` (same architecture)."""
        layers = dict(module.module.named_children())
        for j, name in enumerate(self._linear_names):
            layers[name].weight.copy_(self.params[2 * j][run].transpose(0, 1))
            layers[name].bias.copy_(self.params[2 * j + 1][run])

    def state_dict(self, run: int) -> dict[str, torch.Tensor]:
        """Run ``run``'s parameters as the single run's ``module.state_dict()``."""
        return self.module(run).state_dict()


class StackedPolicy(TensorDictModuleBase):
    """The acting policy of all runs: run ``r`` acts in environment ``r``.

    Reads ``"observation"`` shaped ``(R, obs)`` and writes ``"action"`` ``(R, act)``.
    """

    def __init__(self, net: StackedMLP) -> None:
        super().__init__()
        self.net = net
        self.in_keys = list(net.in_keys)
        self.out_keys = list(net.out_keys)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        inputs = [tensordict.get(k).unsqueeze(-2) for k in self.in_keys]
        out = self.net(self.net.params, *inputs).squeeze(-2)
        tensordict.set(self.out_keys[0], out)
        return tensordict
