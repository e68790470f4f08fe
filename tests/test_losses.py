import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_coach import CorrectivePolicyLoss, HumanModelLoss, corrective_target
from torchrl_coach.objectives.corrective import corrective_policy_loss


class Constant(nn.Module):
    """Outputs a learnable constant, whatever the input: predictions we can write down."""

    def __init__(self, value):
        super().__init__()
        self.value = nn.Parameter(torch.tensor(value, dtype=torch.float32))

    def forward(self, *inputs):
        return self.value.expand(*inputs[0].shape[:-1], -1)


class Affine(nn.Module):
    """H(s, a) = a * w, so that the human model's label depends on the action."""

    def __init__(self, w):
        super().__init__()
        self.w = nn.Parameter(torch.tensor(w))

    def forward(self, observation, action):
        return action * self.w


def policy_of(value):
    return TensorDictModule(Constant(value), ["observation"], ["action"])


def test_corrective_target_clips():
    a = torch.tensor([0.95, 0.0, -0.95])
    h = torch.tensor([1.0, -1.0, -1.0])
    assert torch.allclose(corrective_target(a, h, 0.1, -1.0, 1.0), torch.tensor([1.0, -0.1, -1.0]))


@pytest.mark.parametrize("functional", [True, False])
def test_policy_loss_from_data_by_hand(functional):
    # pi(s) = [0.2, -0.4]; a = [0.0, 0.5], h = [1, -1], e = 0.3
    # target = clip([0.3, 0.2]) ; loss = 0.5 * mean([(0.2-0.3)^2, (-0.4-0.2)^2]) = 0.5*(0.01+0.36)/2
    loss = CorrectivePolicyLoss(policy_of([0.2, -0.4]), error_magnitude=0.3, functional=functional)
    data = TensorDict(
        observation=torch.zeros(1, 3),
        action=torch.tensor([[0.0, 0.5]]),
        feedback=torch.tensor([[1.0, -1.0]]),
        batch_size=[1],
    )
    out = loss(data)["loss_policy"]
    assert out.item() == pytest.approx(0.5 * (0.01 + 0.36) / 2, rel=1e-5)
    out.backward()
    # d loss / d pi = (pi - target) / n, target detached
    grad = loss.actor_network.module.value.grad
    assert torch.allclose(grad, torch.tensor([-0.1, -0.6]) / 2, atol=1e-6)


def test_policy_loss_per_dimension_error_magnitude_and_bounds():
    loss = CorrectivePolicyLoss(
        policy_of([0.0, 0.0]), error_magnitude=[0.5, 0.1], action_low=-0.2, action_high=0.2
    )
    data = TensorDict(
        observation=torch.zeros(1, 3),
        action=torch.tensor([[0.0, 0.0]]),
        feedback=torch.tensor([[1.0, 1.0]]),
        batch_size=[1],
    )
    # targets: clip(0.5) = 0.2 and 0.1 -> 0.5 * (0.04 + 0.01) / 2
    assert loss(data)["loss_policy"].item() == pytest.approx(0.0125, rel=1e-5)


def test_policy_loss_through_human_model_by_hand():
    # pi(s) = [0.5, -0.5]; H(s, a) = a * [1, 2] = [0.5, -1.0]; e = 0.2
    # target = [0.5 + 0.1, -0.5 - 0.2] = [0.6, -0.7]; loss = 0.5 * (0.01 + 0.04) / 2
    human_model = TensorDictModule(
        Affine([1.0, 2.0]), ["observation", "action"], ["predicted_feedback"]
    )
    loss = CorrectivePolicyLoss(
        policy_of([0.5, -0.5]), error_magnitude=0.2, human_model=human_model
    )
    # The batch update reads only the replayed states: the stored a and h must not be used.
    states = TensorDict(observation=torch.zeros(4, 3), batch_size=[4])
    out = loss(states)["loss_policy"]
    assert out.item() == pytest.approx(0.5 * (0.01 + 0.04) / 2, rel=1e-5)
    out.backward()
    assert human_model.module.w.grad is None  # the human model is not trained by this loss


def test_human_model_loss_by_hand():
    human_model = TensorDictModule(
        Constant([0.5, -0.5, 0.0]), ["observation", "action"], ["predicted_feedback"]
    )
    loss = HumanModelLoss(human_model)
    data = TensorDict(
        observation=torch.zeros(2, 3),
        action=torch.zeros(2, 3),
        feedback=torch.tensor([[1.0, -1.0, 0.0], [-1.0, 0.0, 1.0]]),
        batch_size=[2],
    )
    # squared errors: 0.25, 0.25, 0 ; 2.25, 0.25, 1 -> sum 4.0 over 6 -> 0.5 * 4/6
    out = loss(data)["loss_human_model"]
    assert out.item() == pytest.approx(0.5 * 4.0 / 6.0, rel=1e-6)
    assert loss.in_keys == ["observation", "action", "feedback"]


def test_set_keys():
    loss = HumanModelLoss(
        TensorDictModule(Constant([0.0]), ["observation", "action"], ["predicted_feedback"])
    )
    loss.set_keys(feedback="h")
    data = TensorDict(observation=torch.zeros(1, 1), action=torch.zeros(1, 1), h=torch.ones(1, 1))
    data.batch_size = [1]
    assert loss(data)["loss_human_model"].item() == pytest.approx(0.5)
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(nonsense="x")


@pytest.mark.parametrize("e", [0.0, -0.1, [0.1, -1.0], float("nan")])
def test_error_magnitude_must_be_positive(e):
    with pytest.raises(ValueError, match="error_magnitude"):
        CorrectivePolicyLoss(policy_of([0.0, 0.0]), error_magnitude=e)


@pytest.mark.parametrize("functional", [True, False])
def test_reduction_sum_and_none_by_hand(functional):
    # squared errors as in test_policy_loss_from_data_by_hand: 0.01 and 0.36
    data = TensorDict(
        observation=torch.zeros(1, 3),
        action=torch.tensor([[0.0, 0.5]]),
        feedback=torch.tensor([[1.0, -1.0]]),
        batch_size=[1],
    )
    for reduction, want in [
        ("none", torch.tensor([[0.005, 0.18]])),
        ("sum", torch.tensor(0.185)),
        ("mean", torch.tensor(0.0925)),
    ]:
        loss = CorrectivePolicyLoss(
            policy_of([0.2, -0.4]), error_magnitude=0.3, functional=functional, reduction=reduction
        )
        torch.testing.assert_close(loss(data)["loss_policy"], want)
    human_model = TensorDictModule(
        Constant([0.5, -0.5, 0.0]), ["observation", "action"], ["predicted_feedback"]
    )
    batch = TensorDict(
        observation=torch.zeros(2, 3),
        action=torch.zeros(2, 3),
        feedback=torch.tensor([[1.0, -1.0, 0.0], [-1.0, 0.0, 1.0]]),
        batch_size=[2],
    )
    # squared errors 0.25, 0.25, 0 ; 2.25, 0.25, 1 (see test_human_model_loss_by_hand)
    per_element = HumanModelLoss(human_model, functional=functional, reduction="none")
    want = 0.5 * torch.tensor([[0.25, 0.25, 0.0], [2.25, 0.25, 1.0]])
    torch.testing.assert_close(per_element(batch)["loss_human_model"], want)
    total = HumanModelLoss(human_model, functional=functional, reduction="sum")
    assert total(batch)["loss_human_model"].item() == pytest.approx(2.0, rel=1e-6)


def test_mean_reduction_is_the_mean_of_none():
    torch.manual_seed(0)
    predicted, action = torch.randn(20, 4), torch.rand(20, 4) * 2 - 1
    feedback = torch.randint(-1, 2, (20, 4)).float()
    args = (predicted, action, feedback, 0.1, -1.0, 1.0)
    none = corrective_policy_loss(*args, reduction="none")
    assert none.shape == (20, 4)
    torch.testing.assert_close(corrective_policy_loss(*args), none.mean())
    torch.testing.assert_close(corrective_policy_loss(*args, reduction="sum"), none.sum())


def test_unknown_reduction_is_refused():
    with pytest.raises(ValueError, match="reduction='max'"):
        HumanModelLoss(
            TensorDictModule(Constant([0.0]), ["observation", "action"], ["predicted_feedback"]),
            reduction="max",
        )
