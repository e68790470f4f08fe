r"""The losses (TorchRL ``LossModule``\ s) and their functional cores on tensors."""

from torchrl_coach.objectives.corrective import CorrectivePolicyLoss, corrective_target
from torchrl_coach.objectives.human_model import HumanModelLoss, human_model_loss

__all__ = ["CorrectivePolicyLoss", "HumanModelLoss", "corrective_target", "human_model_loss"]
