"""OverlappedCollector: TorchRL's collector interface, the batches of Collector(frames_per_batch=1)."""

import functools

import pytest
import torch
from torchrl.collectors import BaseCollector, Collector
from torchrl.envs import TransformedEnv

from torchrl_coach import SimulatedTeacher, TeacherTransform, make_policy
from torchrl_coach.collectors import OverlappedCollector
from torchrl_coach.envs import make_env, make_oracle

# a short time limit: the steps cross several episode ends, each a reset inside the worker
FACTORY = functools.partial(
    make_env, "plate-slide", seed=3, observation="relative", max_episode_steps=60
)
STEPS = 200


def _policy():
    torch.manual_seed(0)
    return make_policy(6, 4)


def _teacher():
    return SimulatedTeacher(make_oracle("plate-slide"), seed=1)


def _plain_batches(policy, on_step):
    env = TransformedEnv(FACTORY(), TeacherTransform(_teacher()))
    collector = Collector(
        env,
        policy,
        frames_per_batch=1,
        total_frames=STEPS,
        return_same_td=True,
        track_traj_ids=False,
        trust_policy=True,
        auto_register_policy_transforms=False,
    )
    batches = []
    for batch in collector:
        on_step(batch)
        batches.append(batch.clone())
    collector.shutdown()
    return batches


@pytest.mark.parametrize("in_process", [False, True], ids=["worker", "in process"])
@pytest.mark.parametrize("oracle_in_worker", [False, True])
def test_the_batches_and_updates_are_those_of_torchrls_collector(oracle_in_worker, in_process):
    # on_step changes the policy a little at every step, as an update does: the action of
    # step t + 1 must come from the policy after the update of step t in both loops
    def on_step(policy):
        def step(batch):
            with torch.no_grad():
                for p in policy.parameters():
                    p.add_(1e-3 * batch.get(("next", "feedback")).sum())
            return float(batch.get(("next", "feedback")).abs().sum())

        return step

    policy = _policy()
    plain = _plain_batches(policy, on_step(policy))
    policy, teacher = _policy(), _teacher()
    oracle = teacher.oracle
    collector = OverlappedCollector(
        FACTORY,
        policy,
        teacher,
        total_frames=STEPS,
        on_step=on_step(policy),
        template=FACTORY().fake_tensordict(),
        oracle=oracle if oracle_in_worker else None,
        in_process=in_process,
    )
    assert collector.worker.start_method != "in-process" or in_process
    assert isinstance(collector, BaseCollector) and len(collector) == STEPS
    overlapped, updates = [], []
    for batch in collector:
        overlapped.append(batch.clone())
        updates.append(collector.last_update)
    collector.shutdown()
    assert teacher.oracle is oracle  # given back once the steps end
    assert len(overlapped) == len(plain) == STEPS
    assert sum(bool(b["next", "done"]) for b in plain) >= 3
    for mine, theirs in zip(overlapped, plain, strict=True):
        assert theirs.batch_size == (1,) and mine.batch_size == ()  # no time dimension
        theirs = theirs[0]
        assert set(mine.keys(True, True)) == set(theirs.keys(True, True))
        for key in theirs.keys(True, True):
            assert torch.equal(mine[key], theirs[key]), key
    assert updates == [float(b["next", "feedback"].abs().sum()) for b in plain]
    assert collector.state_dict() == {"frames": STEPS}


def test_it_is_iterated_once_and_shuts_down_midway():
    teacher = _teacher()
    oracle = teacher.oracle
    collector = OverlappedCollector(
        FACTORY,
        _policy(),
        teacher,
        total_frames=10,
        on_step=lambda batch: None,
        template=FACTORY().fake_tensordict(),
        oracle=oracle,
    )
    steps = iter(collector)
    next(steps)
    collector.shutdown()  # mid-run: the worker closes, the teacher gets its oracle back
    assert not collector.worker.process.is_alive()
    assert teacher.oracle is oracle
    with pytest.raises(RuntimeError, match="iterated once"):
        next(iter(collector))
    with pytest.raises(NotImplementedError, match="create_env_fn"):
        collector.set_seed(0)


def test_a_negative_number_of_frames_is_refused():
    with pytest.raises(ValueError, match="total_frames must be >= 0"):
        OverlappedCollector(
            FACTORY,
            _policy(),
            _teacher(),
            total_frames=-1,
            on_step=lambda batch: None,
            template=FACTORY().fake_tensordict(),
        )
