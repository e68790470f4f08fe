import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_coach import Oracle, SimulatedTeacher, TeacherTransform, feedback_probability
from torchrl_coach.envs import make_env, make_oracle


class Fixed(Oracle):
    def __init__(self, action):
        self.a = torch.tensor(action)

    def action(self, td):
        return self.a.expand_as(td["action"]).clone()


def step(action):
    return TensorDict(action=torch.tensor(action))


def test_sign_and_threshold():
    teacher = SimulatedTeacher(Fixed([0.0, 0.0, 0.0, 0.0]), alpha=1.0, tau=0.0, epsilon=0.1, seed=0)
    h = teacher(step([0.5, -0.5, 0.1, -0.05]))
    # oracle - agent = [-0.5, 0.5, -0.1, 0.05]: the last two are within epsilon
    assert h.tolist() == [-1.0, 1.0, 0.0, 0.0]
    assert teacher.corrected_steps == 1 and teacher.steps_seen == 1
    assert teacher(step([0.05, 0.0, 0.0, 0.0])).abs().sum() == 0
    assert teacher.feedback_rate == 0.5


def test_probability_schedule_statistically():
    alpha, tau = 0.9, 1.5e-4
    teacher = SimulatedTeacher(Fixed([1.0]), alpha=alpha, tau=tau, epsilon=0.1, seed=1)
    n = 8000
    given = torch.tensor([bool(teacher(step([0.0])).abs().sum()) for _ in range(n)])
    p = feedback_probability(torch.arange(n), alpha, tau)
    # compare the observed counts with the schedule on four windows (3 sigma each)
    for k in range(4):
        sl = slice(k * n // 4, (k + 1) * n // 4)
        expected = float(p[sl].sum())
        sigma = math.sqrt(float((p[sl] * (1 - p[sl])).sum()))
        assert abs(float(given[sl].sum()) - expected) < 3 * sigma
    assert teacher.probability() == pytest.approx(alpha * math.exp(-tau * n))


def test_zero_alpha_never_corrects_and_stream_is_seeded():
    silent = SimulatedTeacher(Fixed([1.0]), alpha=0.0, tau=0.0, seed=0)
    assert all(silent(step([0.0])).abs().sum() == 0 for _ in range(200))
    a = SimulatedTeacher(Fixed([1.0]), alpha=0.5, tau=0.0, seed=3)
    b = SimulatedTeacher(Fixed([1.0]), alpha=0.5, tau=0.0, seed=3)
    assert [a(step([0.0])).item() for _ in range(50)] == [b(step([0.0])).item() for _ in range(50)]


def test_batched_streams_match_single_runs():
    seeds = [4, 5, 6]
    batched = SimulatedTeacher(Fixed([1.0]), alpha=0.5, tau=0.0, seed=seeds)
    singles = [SimulatedTeacher(Fixed([1.0]), alpha=0.5, tau=0.0, seed=s) for s in seeds]
    for _ in range(30):
        hb = batched(TensorDict(action=torch.zeros(3, 1), batch_size=[3]))
        hs = torch.stack([t(step([0.0])) for t in singles])
        assert torch.equal(hb, hs)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"alpha": 1.5}, "alpha"), ({"alpha": -0.1}, "alpha"), ({"tau": -1.0}, "tau")],
)
def test_bad_schedule_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SimulatedTeacher(Fixed([0.0]), **kwargs)


def test_state_dict_round_trip():
    a = SimulatedTeacher(Fixed([1.0]), alpha=0.5, tau=0.0, seed=0)
    for _ in range(10):
        a(step([0.0]))
    b = SimulatedTeacher(Fixed([1.0]), alpha=0.5, tau=0.0, seed=99)
    b.load_state_dict(a.state_dict())
    assert [a(step([0.0])).item() for _ in range(20)] == [b(step([0.0])).item() for _ in range(20)]
    assert (a.t, a.steps_seen) == (b.t, b.steps_seen)


def test_transform_on_metaworld_passes_check_env_specs():
    teacher = SimulatedTeacher(make_oracle("plate-slide"), alpha=1.0, tau=0.0, seed=0)
    env = TransformedEnv(make_env("plate-slide", seed=0), TeacherTransform(teacher))
    check_env_specs(env)
    rollout = env.rollout(20)
    h = rollout["next", "feedback"]
    assert h.shape == (20, 4)
    assert set(h.unique().tolist()) <= {-1.0, 0.0, 1.0}
    # with alpha=1 every step where the random policy is off by > epsilon is corrected
    oracle = make_oracle("plate-slide")
    expected = torch.sign(oracle.action(rollout) - rollout["action"])
    off = (oracle.action(rollout) - rollout["action"]).abs() > 0.1
    assert torch.equal(h, torch.where(off, expected, torch.zeros_like(expected)))
    assert rollout["feedback"][0].abs().sum() == 0  # nothing before the first step
