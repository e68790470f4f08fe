"""The corrections buffer: TorchRL replay buffers of ``(observation, action, feedback)``."""

from torchrl_coach.data.buffer import CORRECTION_KEYS, make_correction_buffer

__all__ = ["CORRECTION_KEYS", "make_correction_buffer"]
