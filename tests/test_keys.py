"""Non-default keys, the TorchRL way: a loop of one's own with the observation, the action
and the feedback renamed trains exactly as the loop with the default keys."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, RenameTransform, TransformedEnv

from torchrl_coach import (
    CoachUpdater,
    SimulatedTeacher,
    TeacherTransform,
    make_correction_buffer,
    make_human_model,
    make_policy,
)
from torchrl_coach.envs import make_env, make_oracle
from torchrl_coach.trainers.updater import FastPath

STEPS = 60
DEFAULT = {"observation": "observation", "action": "action", "feedback": "feedback"}
RENAMED = {"observation": "obs", "action": ("agent", "act"), "feedback": "h"}


def train(method, keys, fast_path):
    torch.manual_seed(0)
    teacher = SimulatedTeacher(make_oracle("plate-slide"), alpha=0.9, tau=1.5e-5, seed=0)
    # The teacher judges the action the base env receives; the rename comes after it.
    transforms = [TeacherTransform(teacher, feedback_key=keys["feedback"])]
    if keys is not DEFAULT:
        transforms.append(
            RenameTransform(
                [keys_of(DEFAULT)[0]],
                [keys_of(keys)[0]],
                in_keys_inv=[DEFAULT["action"]],
                out_keys_inv=[keys["action"]],
            )
        )
    env = TransformedEnv(make_env("plate-slide", seed=0), Compose(*transforms))
    obs_key, action_key, feedback_key = keys_of(keys)
    policy = make_policy(6, 4, observation_key=obs_key, action_key=action_key)
    human_model = make_human_model(
        6, 4, observation_key=obs_key, action_key=action_key, predicted_feedback_key="h_hat"
    )
    updater = CoachUpdater(
        method,
        policy=policy,
        human_model=human_model,
        buffer=make_correction_buffer(1000, batch_size=5),
        error_magnitude=0.1,
        action_spec=env.full_action_spec[action_key],
        buffer_sampling_rate=3,
        observation_key=obs_key,
        action_key=action_key,
        feedback_key=feedback_key,
        predicted_feedback_key="h_hat",
        fast_path=fast_path,
    )
    torch.manual_seed(1)  # the buffer's sampling draws
    td = env.reset()
    for _ in range(STEPS):
        with torch.no_grad():
            td = policy(td)
        td, next_td = env.step_and_maybe_reset(td)
        updater.step(td)
        td = next_td
    return updater


def keys_of(keys):
    return keys["observation"], keys["action"], keys["feedback"]


@pytest.mark.parametrize("method", ["d_coach", "bd_coach"])
def test_renamed_keys_train_as_the_default_keys(method):
    want = train(method, DEFAULT, fast_path=True)
    assert want.counts["single"] > 0 and want.counts["policy_batch"] > 0
    entries, losses = want.buffer[:], want.pop_losses()
    for fast_path in (True, False):
        got = train(method, RENAMED, fast_path=fast_path)
        # The plain networks read the renamed keys: the fast path still applies.
        assert got.fast_path == FastPath(fast_path, fast_path, fast_path, fast_path)
        assert got.counts == want.counts
        for (name, v), w in zip(got.policy.state_dict().items(), want.policy.state_dict().values()):
            assert torch.equal(v, w), name
        if method == "bd_coach":
            for v, w in zip(
                got.human_model.state_dict().values(), want.human_model.state_dict().values()
            ):
                assert torch.equal(v, w)
        assert got.pop_losses() == losses
        # The corrections are stored at the updater's keys.
        stored = got.buffer[:]
        for renamed, default in zip(keys_of(RENAMED), keys_of(DEFAULT)):
            assert torch.equal(stored.get(renamed), entries.get(default))


def test_mismatched_keys_are_refused_before_any_update():
    policy = make_policy(6, 4, observation_key="obs")

    def refused(match, method="d_coach", **keys):
        with pytest.raises(ValueError, match=match):
            CoachUpdater(
                method,
                policy=policy,
                buffer=make_correction_buffer(10, batch_size=2),
                error_magnitude=0.1,
                **keys,
            )

    refused("observation_key='obs'")
    refused("not action_key='act'", observation_key="obs", action_key="act")
    refused(
        "predicted_feedback_key='h_hat'",
        "bd_coach",
        human_model=make_human_model(6, 4, observation_key="obs"),
        observation_key="obs",
        predicted_feedback_key="h_hat",
    )
    refused(
        "the human model reads",
        "bd_coach",
        human_model=make_human_model(6, 4),
        observation_key="obs",
    )
    refused("name the entry under 'next'", observation_key="obs", feedback_key=("next", "h"))


def test_a_teacher_that_finds_no_action_names_the_key():
    teacher = SimulatedTeacher(make_oracle("plate-slide"), seed=0)
    teacher.action_key = "act"
    with pytest.raises(KeyError, match="'act'"):
        teacher(TensorDict(action=torch.zeros(4), state=torch.zeros(39)))
