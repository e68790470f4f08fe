"""The networks: the policy ``pi(s)`` and the human model ``H(s, a)``."""

from torchrl_coach.modules.models import make_human_model, make_policy

__all__ = ["make_human_model", "make_policy"]
