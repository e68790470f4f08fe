import copy

import pytest
import torch
from tensordict import TensorDict

from torchrl_coach import CoachUpdater, make_correction_buffer, make_human_model, make_policy
from torchrl_coach.trainers.updater import FastPath, plan_step

H = torch.tensor([1.0, 0.0, -1.0])
ZERO = torch.zeros(3)


def transition(h):
    td = TensorDict(observation=torch.randn(5), action=torch.rand(3) * 2 - 1)
    td["next", "feedback"] = h
    return td


def make(method, b=3, batch_size=2, fast_path=True, human_model_feedback="continuous"):
    torch.manual_seed(0)
    policy, human_model = make_policy(5, 3), make_human_model(5, 3)
    updater = CoachUpdater(
        method,
        policy=policy,
        human_model=human_model,
        buffer=make_correction_buffer(100, batch_size=batch_size),
        error_magnitude=0.1,
        buffer_sampling_rate=b,
        fast_path=fast_path,
        human_model_feedback=human_model_feedback,
    )
    sampled_at = []
    sample = updater._sample  # every mini-batch is drawn here

    def recording_sample():
        sampled_at.append(len(updater.buffer))
        return sample()

    updater._sample = recording_sample
    return updater, sampled_at


# feedback at t = 1..9: corrections at t = 1, 4, 5, 7, 9; b = 3 schedules t = 3, 6, 9.
SEQUENCE = [H, ZERO, ZERO, H, H, ZERO, H, ZERO, H]


def summary(info):
    return (info["single_update"], info["human_model_update"], info["policy_batch_update"])


def test_bd_coach_schedule():
    updater, sampled_at = make("bd_coach")
    got = [summary(updater.step(transition(h))) for h in SEQUENCE]
    assert got == [
        (True, False, 0),  # t=1 corrected, but the buffer holds 1 < 2
        (False, False, 0),  # t=2 nothing
        (False, False, 0),  # t=3 scheduled, still 1 < 2 in the buffer
        (True, True, 1),  # t=4 corrected: appended (2), single, H then pi batch updates
        (True, True, 1),  # t=5 corrected
        (False, True, 1),  # t=6 scheduled only
        (True, True, 1),  # t=7 corrected
        (False, False, 0),  # t=8 nothing
        (True, True, 1),  # t=9 corrected and scheduled: one batch update, not two
    ]
    # BD-COACH appends before sampling: the new correction is replayable at once.
    assert sampled_at == [2, 3, 3, 4, 5]
    assert updater.counts == {"single": 5, "human_model": 5, "policy_batch": 5, "corrections": 5}


def test_d_coach_schedule():
    updater, sampled_at = make("d_coach")
    got = [summary(updater.step(transition(h))) for h in SEQUENCE]
    assert got == [
        (True, False, 0),  # t=1 corrected: single; buffer empty, then appended (1)
        (False, False, 0),
        (False, False, 0),  # t=3 scheduled, 1 < 2
        (True, False, 0),  # t=4 corrected: 1 < 2 before the append, appended (2)
        (True, False, 1),  # t=5 corrected: batch update from the 2 old corrections, append (3)
        (False, False, 1),  # t=6 scheduled
        (True, False, 1),  # t=7 corrected
        (False, False, 0),
        (True, False, 2),  # t=9 corrected (line 11) and scheduled (line 15)
    ]
    # line 11 samples before line 12 appends: t=5 sees 2 entries, t=6 3, t=7 3 (its own
    # correction not yet in), t=9 4 before its append and 5 for the scheduled update.
    assert sampled_at == [2, 3, 3, 4, 5]


@pytest.mark.parametrize("method", ["bd_coach", "d_coach"])
def test_no_update_leaves_everything_bit_identical(method):
    updater, _ = make(method, b=1000)
    for h in [H, H, H]:  # fill the buffer and create optimizer state
        updater.step(transition(h))
    params = copy.deepcopy(updater.policy.state_dict())
    hm = copy.deepcopy(updater.human_model.state_dict()) if updater.human_model else None
    opt = copy.deepcopy(updater.policy_optimizer.state_dict())
    info = updater.step(transition(ZERO))
    assert summary(info) == (False, False, 0)
    for k, v in updater.policy.state_dict().items():
        assert torch.equal(v, params[k])
    if hm is not None:
        for k, v in updater.human_model.state_dict().items():
            assert torch.equal(v, hm[k])
    for k, v in updater.policy_optimizer.state_dict()["state"].items():
        for name, value in v.items():
            assert torch.equal(value, opt["state"][k][name])


def test_single_update_moves_policy_towards_target():
    updater, _ = make("bd_coach", b=1000, batch_size=50)
    obs = torch.randn(5)
    with torch.no_grad():
        a = updater.policy(TensorDict(observation=obs))["action"].clone()
    td = TensorDict(observation=obs, action=a)
    td["next", "feedback"] = H
    before = updater.human_model.state_dict()["module.0.weight"].clone()
    updater.step(td)
    with torch.no_grad():
        a_after = updater.policy(TensorDict(observation=obs))["action"]
    # feedback +1 on dim 0, -1 on dim 2: the action moved that way
    assert a_after[0] > a[0] and a_after[2] < a[2]
    # buffer too small for a batch update: the human model did not change
    assert torch.equal(updater.human_model.state_dict()["module.0.weight"], before)


def test_plan_step_is_elementwise():
    corrected = torch.tensor([True, False, False, True])
    buffer_len = torch.tensor([5, 5, 0, 0])
    plan = plan_step("bd_coach", 10, corrected, buffer_len, batch_size=2, b=10)
    assert plan.batch_update.tolist() == [True, True, False, False]
    plan = plan_step("d_coach", 7, corrected, buffer_len, batch_size=2, b=10)
    assert plan.batch_before_append.tolist() == [True, False, False, False]
    assert plan.batch_update.tolist() == [False, False, False, False]


def test_bad_arguments():
    policy = make_policy(5, 3)
    buffer = make_correction_buffer(10, batch_size=2)
    with pytest.raises(ValueError, match="needs a human_model"):
        CoachUpdater("bd_coach", policy=policy, buffer=buffer, error_magnitude=0.1)
    with pytest.raises(ValueError, match="unknown method"):
        CoachUpdater("tamer", policy=policy, buffer=buffer, error_magnitude=0.1)
    with pytest.raises(ValueError, match="buffer_sampling_rate"):
        CoachUpdater(
            "d_coach", policy=policy, buffer=buffer, error_magnitude=0.1, buffer_sampling_rate=0
        )


def test_state_dict_round_trip():
    a, _ = make("bd_coach")
    for h in SEQUENCE:
        a.step(transition(h))
    b, _ = make("bd_coach")
    b.load_state_dict(a.state_dict())
    assert b.t == a.t and b.counts == a.counts
    for k, v in a.human_model.state_dict().items():
        assert torch.equal(v, b.human_model.state_dict()[k])
    with pytest.raises(ValueError, match="method"):
        c, _ = make("d_coach")
        c.load_state_dict(a.state_dict())


def _run_updates(method, fast_path, human_model_feedback="continuous"):
    # fast_path=False: every update through the loss modules' forward, buffer.add and
    # buffer.sample, and torch.optim's step
    updater, _ = make(method, b=3, batch_size=2, fast_path=fast_path,
                      human_model_feedback=human_model_feedback)  # fmt: skip
    want = fast_path if isinstance(fast_path, FastPath) else FastPath(*(fast_path,) * 4)
    assert updater.fast_path == want
    torch.manual_seed(1)
    steps = [transition(h) for h in SEQUENCE * 4]
    torch.manual_seed(2)  # the buffer's sampling draws
    infos = [updater.step(td) for td in steps]
    return updater, infos


@pytest.mark.parametrize(
    "method, human_model_feedback",
    [("d_coach", "continuous"), ("bd_coach", "continuous"), ("bd_coach", "rounded")],
)
@pytest.mark.parametrize(
    "fast_path",
    [
        True,
        FastPath(networks=True, buffer=True, adam=True, gradients=False),
        FastPath(networks=True, buffer=False, adam=False, gradients=True),
    ],
    ids=["closed-form gradients", "autograd", "closed form, torch's Adam and buffer calls"],
)
def test_hot_path_equals_the_losses_buffer_sample_and_torch_adam_bit_for_bit(
    method, human_model_feedback, fast_path
):
    fast, fast_infos = _run_updates(method, fast_path, human_model_feedback)
    slow, slow_infos = _run_updates(method, False, human_model_feedback)
    assert fast_infos == slow_infos and fast.counts == slow.counts
    assert fast.counts["policy_batch"] > 0
    for a, b in [(fast.policy, slow.policy), (fast.human_model, slow.human_model)]:
        if a is None:
            continue
        for (name, v), w in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(v, w), name
    for a, b in [(fast.policy_optimizer, slow.policy_optimizer)]:
        for sa, sb in zip(a.state_dict()["state"].values(), b.state_dict()["state"].values()):
            assert all(torch.equal(sa[k], sb[k]) for k in ("step", "exp_avg", "exp_avg_sq"))
    assert len(fast.buffer) == len(slow.buffer) == fast.counts["corrections"]
    for key in ("observation", "action", "feedback"):
        assert torch.equal(fast.buffer[:][key], slow.buffer[:][key])
    assert fast.pop_losses() == slow.pop_losses()


def test_modules_other_than_plain_tensordict_modules_take_the_losses_path():
    from tensordict.nn import TensorDictSequential

    torch.manual_seed(0)
    policy = TensorDictSequential(make_policy(5, 3))
    updater = CoachUpdater(
        "d_coach",
        policy=policy,
        buffer=make_correction_buffer(100, batch_size=2),
        error_magnitude=0.1,
    )
    assert updater.fast_path == FastPath(networks=False, buffer=True, adam=True)
    for h in SEQUENCE:
        updater.step(transition(h))
    assert updater.counts["single"] == 5 and updater.counts["policy_batch"] > 0


def test_a_buffer_with_a_transform_or_another_sampler_is_used_through_its_own_calls():
    from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
    from torchrl.envs.transforms import Transform

    def updater_with(buffer):
        return CoachUpdater("d_coach", policy=make_policy(5, 3), buffer=buffer, error_magnitude=0.1)

    assert updater_with(make_correction_buffer(100, batch_size=2)).fast_path.buffer
    with_transform = make_correction_buffer(100, batch_size=2)
    with_transform.append_transform(Transform())  # an identity, but a transform
    updater = updater_with(with_transform)
    assert updater.fast_path == FastPath(networks=True, buffer=False, adam=True, gradients=True)
    for h in SEQUENCE:
        updater.step(transition(h))
    assert updater.counts["policy_batch"] > 0 and len(with_transform) == 5
    without_replacement = TensorDictReplayBuffer(
        storage=LazyTensorStorage(100), sampler=SamplerWithoutReplacement(), batch_size=2
    )
    updater = updater_with(without_replacement)
    assert not updater.fast_path.buffer
    for h in SEQUENCE:
        updater.step(transition(h))
    assert updater.counts["policy_batch"] > 0 and len(without_replacement) == 5


def test_rounded_human_model_feedback_changes_only_the_policy_batch_labels():
    """BD-COACH with round(H): the same schedule and human model training, other policy steps."""
    runs = {f: _run_updates("bd_coach", True, f) for f in ("continuous", "rounded")}
    (cont, cont_infos), (rounded, rounded_infos) = runs["continuous"], runs["rounded"]
    assert cont_infos == rounded_infos and cont.counts == rounded.counts
    # the first policy batch update already differs (its labels do), and from then on the
    # human model sees other actions: every weight may move, none is required to stay
    assert any(
        not torch.equal(v, w)
        for v, w in zip(cont.policy.state_dict().values(), rounded.policy.state_dict().values())
    )
    with pytest.raises(ValueError, match="human_model_feedback.*'continuous', 'rounded'"):
        make("bd_coach", human_model_feedback="round")
