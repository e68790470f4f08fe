"""What the two COACH losses share: the half squared error and the module plumbing.

Both losses of the thesis are ``0.5 * mean((predicted - target)^2)`` (the human
model's onto ``h``, the policy's onto ``clip(a + e h)``). :func:`half_squared_error`
is that arithmetic on tensors, written once: the loss modules' ``forward``
calls it, and so do the updaters that call the networks on tensors
(``updater.py``, and ``vectorized.py`` for stacked runs).
"""

from __future__ import annotations

import contextlib
import warnings
from typing import Literal

import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives.common import LossModule

Reduction = Literal["mean", "sum", "none"]
REDUCTIONS = ("mean", "sum", "none")


def check_reduction(reduction: str | None) -> str:
    """TorchRL's convention: ``None`` is ``"mean"``; anything but mean/sum/none is refused."""
    if reduction is None:
        return "mean"
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction={reduction!r}: choose one of {list(REDUCTIONS)}.")
    return reduction


def half_squared_error(
    predicted: torch.Tensor,
    target: torch.Tensor,
    *,
    reduction: Reduction = "mean",
    run_dims: int = 0,
) -> torch.Tensor:
    """``0.5 * (predicted - target)^2``, reduced as TorchRL's losses reduce.

    Args:
        predicted, target: tensors of one shape, ``(*runs, *batch, features)``.

    Keyword Args:
        reduction: ``"mean"`` (the thesis' loss) averages over every element,
            ``"sum"`` adds them, ``"none"`` keeps one value per element.
        run_dims: leading dimensions that index independent runs stacked in one
            tensor (``vectorized.py``): ``"mean"`` and ``"sum"`` reduce each run
            on its own and return one value per run. ``0`` for a single run.

    Examples:
        >>> import torch
        >>> from torchrl_coach.objectives.common import half_squared_error
        >>> predicted, target = torch.tensor([[0.5, -0.5]]), torch.tensor([[1.0, 0.5]])
        >>> half_squared_error(predicted, target)  # 0.5 * (0.25 + 1.0) / 2
        tensor(0.3125)
        >>> half_squared_error(predicted, target, reduction="none")
        tensor([[0.1250, 0.5000]])
        >>> stacked = torch.stack([predicted, target])  # two runs of one element each
        >>> half_squared_error(stacked, torch.zeros(2, 1, 2), run_dims=1)
        tensor([0.1250, 0.3125])
    """
    if reduction == "none":
        return 0.5 * (predicted - target).pow(2)
    squared = (predicted - target).pow(2)
    dims = tuple(range(run_dims, squared.ndim))
    if reduction == "mean":
        return 0.5 * (squared.mean() if run_dims == 0 else squared.mean(dim=dims))
    if reduction == "sum":
        return 0.5 * (squared.sum() if run_dims == 0 else squared.sum(dim=dims))
    raise ValueError(f"reduction={reduction!r}: choose one of {list(REDUCTIONS)}.")


class CoachLossBase(LossModule):
    """A :class:`~torchrl.objectives.LossModule` whose modules are functional or not.

    ``functional=True`` (TorchRL's way) holds a module's parameters in
    ``<name>_params``, so they can be swapped or stacked with
    ``to_module``/``vmap``; ``functional=False`` calls the module as it is,
    which saves the parameter swap at every call on a per-step hot path.
    ``reduction`` is TorchRL's (``"mean"``, ``"sum"`` or ``"none"``).
    """

    def __init__(self, *, functional: bool = True, reduction: Reduction | None = None) -> None:
        self._functional = functional
        super().__init__()
        self.reduction = check_reduction(reduction)

    @property
    def functional(self) -> bool:
        return self._functional

    def _register(self, module: TensorDictModule | None, name: str) -> None:
        if module is not None and self.functional:
            with warnings.catch_warnings():
                # TorchRL asks every loss to declare target_<name>_params, even one
                # that makes no target network (create_target_params=False, as here).
                warnings.filterwarnings(
                    "ignore", message=f"The name target_{name}_params wasn't part of"
                )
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
