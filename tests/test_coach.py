"""Basic COACH (Algorithm 2) on the update engine, against the pseudocode."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_coach import CoachUpdater, make_correction_buffer, make_policy
from torchrl_coach.trainers.updater import plan_step

H = torch.tensor([1.0, 0.0, -1.0])
ZERO = torch.zeros(3)
# feedback at t = 1..9: corrections at t = 1, 4, 5, 7, 9 (as in test_updater.py)
SEQUENCE = [H, ZERO, ZERO, H, H, ZERO, H, ZERO, H]


def transition(g, h):
    td = TensorDict(
        observation=torch.randn(5, generator=g), action=torch.rand(3, generator=g) * 2 - 1
    )
    td["next", "feedback"] = h
    return td


def test_coach_schedule_is_algorithm_2_line_by_line():
    torch.manual_seed(0)
    policy = make_policy(5, 3)
    updater = CoachUpdater("coach", policy=policy, buffer=None, error_magnitude=0.1)
    # a copy updated by hand: line 10, one SGD (here Adam, as for every method) step on
    # the pair (s_t, a_t + e h_t), with torch's own fused Adam and the half mean squared error
    torch.manual_seed(0)
    reference = make_policy(5, 3)
    adam = torch.optim.Adam(reference.parameters(), lr=1e-3, fused=True)
    g = torch.Generator().manual_seed(1)
    for t, h in enumerate(SEQUENCE, start=1):
        td = transition(g, h)
        info = updater.step(td)
        corrected = bool(h.any())  # line 7
        assert info == {
            "corrected": corrected,
            "single_update": corrected,  # lines 8-10
            "human_model_update": False,  # no human model
            "policy_batch_update": 0,  # no buffer, no batch update, also at t mod b == 0
        }, t
        if corrected:  # lines 8-9: a_target = a_t + e h_t, within the default bounds [-1, 1]
            target = torch.clamp(td["action"] + 0.1 * h, -1.0, 1.0).unsqueeze(0)
            loss = 0.5 * ((reference.module(td["observation"].unsqueeze(0)) - target) ** 2).mean()
            adam.zero_grad()
            loss.backward()
            adam.step()
        for p, q in zip(policy.parameters(), reference.parameters(), strict=True):
            assert torch.equal(p, q), t
    assert updater.counts == {"single": 5, "human_model": 0, "policy_batch": 0, "corrections": 5}
    assert updater.buffer is None and updater.human_model is None
    assert set(updater.pop_losses()) == {"loss_single_update"}


def test_plan_for_coach_is_the_single_update_only_elementwise():
    corrected = torch.tensor([True, False, True, False])
    buffer_len = torch.tensor([0, 0, 50, 50])
    plan = plan_step("coach", 10, corrected, buffer_len, batch_size=2, b=10)  # scheduled step
    assert plan.single_update.tolist() == [True, False, True, False]
    for field in (plan.batch_before_append, plan.append, plan.batch_update):
        assert field.tolist() == [False] * 4


def test_coach_keeps_no_buffer_and_the_others_need_one():
    policy = make_policy(5, 3)
    with pytest.raises(ValueError, match="keeps no corrections buffer"):
        CoachUpdater("coach", policy=policy, buffer=make_correction_buffer(20), error_magnitude=0.1)
    with pytest.raises(ValueError, match="needs a corrections buffer"):
        CoachUpdater("d_coach", policy=policy, buffer=None, error_magnitude=0.1)
