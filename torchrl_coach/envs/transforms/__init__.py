"""TorchRL transforms of this package."""

from torchrl_coach.envs.transforms.teacher import TeacherTransform, has_feedback

__all__ = ["TeacherTransform", "has_feedback"]
