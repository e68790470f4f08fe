"""One check per setting, shared by the config checks and the components.

Each function takes the value and the name to report it under (the config key,
``teacher.alpha``, or a constructor argument, ``alpha``), returns the value in
its type and raises ``ValueError("<name>=<value>: <what is allowed>")``. The
recipes' :func:`~torchrl_coach.runs.experiment.validate_config` calls them on a
whole config before anything is built; the components (teacher, buffer,
updater, loss, teaching session) call the same functions on their arguments,
so a rule is written once.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from typing import Any

import torch
from omegaconf import OmegaConf


def _fail(name: str, value: Any, allowed: str) -> ValueError:
    return ValueError(f"{name}={value!r}: {allowed}")


def integer(value: Any, name: str, low: int = 1) -> int:
    """An int (not a bool, not a string of digits) ``>= low``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise _fail(name, value, f"must be an integer >= {low}.")
    return int(value)


def number(value: Any, name: str) -> float:
    """A finite int or float (Hydra reads ``1e-3`` as a float, ``abc`` as a string)."""
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not real or not math.isfinite(value):
        raise _fail(name, value, "must be a finite number.")
    return float(value)


def positive(value: Any, name: str) -> float:
    """A finite number ``> 0``: learning rates, speeds, periods."""
    v = number(value, name)
    if not v > 0:
        raise _fail(name, value, "must be > 0.")
    return v


def boolean(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise _fail(name, value, "must be true or false.")
    return value


def boolean_or_auto(value: Any, name: str) -> bool | str:
    """``true``, ``false`` or ``"auto"`` (the software decides, see where it is read)."""
    if value != "auto" and not isinstance(value, bool):
        raise _fail(name, value, "must be true, false or auto.")
    return value


def choice(value: Any, name: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise _fail(name, value, f"choose one of {list(choices)}.")
    return value


def optional(check: Callable[..., Any], value: Any, name: str, *args: Any) -> Any:
    """``None``, or what ``check`` accepts."""
    return None if value is None else check(value, name, *args)


# --- the method's settings (thesis Table 4.1, section 4.1.5) -----------------------------
def probability(value: Any, name: str) -> float:
    """A probability: ``teacher.alpha``, a noise model's ``sign_flip`` or ``missed``."""
    v = number(value, name)
    if not 0.0 <= v <= 1.0:
        raise _fail(name, value, "must lie in [0, 1] (a probability).")
    return v


def learning_rate(value: Any, name: str = "learning rate") -> float:
    return positive(value, name)


def alpha(value: Any, name: str = "alpha") -> float:
    """``alpha`` of ``P_h = alpha * exp(-tau * t)``: a probability."""
    return probability(value, name)


def tau(value: Any, name: str = "tau") -> float:
    """``tau`` of ``P_h = alpha * exp(-tau * t)``: a decay rate."""
    v = number(value, name)
    if not v >= 0.0:
        raise _fail(name, value, "must be >= 0 (a decay rate).")
    return v


def epsilon(value: Any, name: str = "epsilon") -> float:
    """The teacher's tolerance: no correction on a dimension within ``epsilon``."""
    v = number(value, name)
    if not v >= 0.0:
        raise _fail(name, value, "must be >= 0 (a distance).")
    return v


def direction_error(value: Any, name: str = "teacher.noise.direction_deg") -> float:
    """The teacher's directional error: an angle in degrees, ``0 <= angle <= 180``."""
    v = number(value, name)
    if not 0.0 <= v <= 180.0:
        raise _fail(name, value, "an angle in degrees, in [0, 180] (0: no directional error).")
    return v


def reaction_delay(value: Any, name: str = "teacher.noise.delay_steps") -> int:
    """The teacher's reaction delay in time steps: an integer ``>= 0``."""
    return integer(value, name, 0)


def action_noise_std(value: Any, name: str = "teacher.noise.action_std") -> float:
    """The standard deviation of Gaussian noise on the teacher's action: ``>= 0``."""
    v = number(value, name)
    if not v >= 0.0:
        raise _fail(name, value, "must be >= 0 (a standard deviation; 0: no noise).")
    return v


def batch_size(value: Any, name: str = "batch_size") -> int:
    return integer(value, name, 1)


def buffer_size(value: Any, sampling_size: Any, name: str = "buffer_size") -> int:
    """``K``: a mini-batch of ``sampling_size`` must fit."""
    if isinstance(value, bool) or not isinstance(value, int) or value < max(1, sampling_size):
        raise _fail(
            name,
            value,
            f"K must be a positive integer at least the sampling size (batch_size="
            f"{sampling_size}), or a mini-batch could never be drawn.",
        )
    return value


def buffer_sampling_rate(value: Any, name: str = "buffer_sampling_rate") -> int:
    """``b``: a batch update every ``b`` steps."""
    return integer(value, name, 1)


def error_magnitude(
    value: Any, name: str = "error_magnitude", action_dim: int | None = None
) -> float | list[float]:
    """``e``: a number > 0, or one per action dimension."""
    if isinstance(value, torch.Tensor):
        value = value.tolist()
    if OmegaConf.is_list(value) or isinstance(value, list | tuple):
        values = list(value)
        allowed = "e must be > 0: a number, or a list of one number per action dimension"
        if not values or any(
            isinstance(v, bool) or not isinstance(v, int | float) or not (v > 0) or v == math.inf
            for v in values
        ):
            raise _fail(name, values, allowed + ".")
        if action_dim is not None and len(values) not in (1, action_dim):
            raise _fail(name, values, f"{len(values)} values for {action_dim} action dimensions.")
        return [float(v) for v in values]
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < math.inf:
        raise _fail(name, value, "e must be > 0 (or a list, one value per action dimension).")
    return float(value)


def dead_zone(value: Any, name: str = "dead_zone") -> float:
    """A gamepad stick's dead zone: deflections up to it count as none."""
    v = number(value, name)
    if not 0.0 <= v < 1.0:
        raise _fail(name, value, "must lie in [0, 1).")
    return v


def layer_sizes(value: Any, name: str) -> list[int]:
    """Hidden layer widths: a non-empty list of integers >= 1."""
    if OmegaConf.is_list(value):
        value = list(value)
    if (
        not isinstance(value, list | tuple)
        or not value
        or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in value)
    ):
        raise _fail(name, value, "must be a list of integers >= 1, e.g. [256, 128].")
    return list(value)


def seed(value: Any, name: str = "seed") -> int:
    """A seed for torch and the simulators (numpy takes 0 .. 2**32 - 1)."""
    v = integer(value, name, 0)
    if v >= 2**32:
        raise _fail(name, value, "must be below 2**32.")
    return v


def teacher_as_saved(teacher: Any) -> dict[str, Any]:
    """A run's ``teacher:`` config with the settings added after runs were first saved made
    canonical, so that a config saved before a setting existed reads as what then ran.

    * ``oracle_action`` (simulated teacher): absent means ``"clipped"``, the only comparison
      there was before the setting existed (the thesis' ``raw`` is today's default);
    * ``noise``: every level 0 is the noiseless teacher, which is what a config without
      ``noise`` ran, so it is dropped.

    The one rule for resuming a run, labelling a run's results and matching grid cells.
    """
    if teacher is None:
        return {}
    plain = (
        OmegaConf.to_container(teacher, resolve=True) if OmegaConf.is_config(teacher) else teacher
    )
    out = dict(plain)
    if out.get("kind") == "simulated":
        out.setdefault("oracle_action", "clipped")
    if isinstance(out.get("noise"), dict) and not any(out["noise"].values()):
        del out["noise"]
    return out


__all__ = [
    "action_noise_std",
    "alpha",
    "batch_size",
    "boolean",
    "buffer_sampling_rate",
    "buffer_size",
    "choice",
    "dead_zone",
    "direction_error",
    "epsilon",
    "error_magnitude",
    "integer",
    "layer_sizes",
    "learning_rate",
    "number",
    "optional",
    "positive",
    "probability",
    "reaction_delay",
    "seed",
    "tau",
    "teacher_as_saved",
]
