"""Collectors: TorchRL's collector interface for the overlapped training loop."""

from torchrl_coach.collectors.overlapped import OverlappedCollector

__all__ = ["OverlappedCollector"]
