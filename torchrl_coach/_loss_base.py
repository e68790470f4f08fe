"""What the two COACH losses share: modules that may or may not be functionalized."""

from __future__ import annotations

import contextlib

import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives.common import LossModule


class CoachLossBase(LossModule):
    """A :class:`~torchrl.objectives.LossModule` whose modules are functional or not.

    ``functional=True`` (TorchRL's way) holds a module's parameters in
    ``<name>_params``, so they can be swapped or stacked with
    ``to_module``/``vmap``; ``functional=False`` calls the module as it is,
    which saves the parameter swap at every call on a per-step hot path.
    """

    def __init__(self, *, functional: bool = True) -> None:
        self._functional = functional
        super().__init__()

    @property
    def functional(self) -> bool:
        return self._functional

    def _register(self, module: TensorDictModule | None, name: str) -> None:
        if module is not None and self.functional:
            self.convert_to_functional(module, name)
        else:
            setattr(self, name, module)
            setattr(self, f"{name}_params", None)

    def _params(self, name: str) -> contextlib.AbstractContextManager:
        """Context in which module ``name`` runs with this loss's parameters."""
        params = getattr(self, f"{name}_params")
        if params is None:
            return contextlib.nullcontext()
        return params.to_module(getattr(self, name))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator in these losses


def half_mean_squared_error(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``0.5 * mean((predicted - target)^2)``: the form of both COACH losses."""
    return 0.5 * (predicted - target).pow(2).mean()
