"""HG-DAgger (torchrl_coach/trainers/hg_dagger.py): the schedule step by step, and a short run through
recipes/train.py on plate-slide."""

import math

import torch
from tensordict import TensorDict
from test_recipe import train
from torchrl.data import Bounded

from torchrl_coach import Oracle, SimulatedTeacher, make_correction_buffer, make_policy
from torchrl_coach.runs.experiment import load_policy
from torchrl_coach.runs.tracking import read_scalars
from torchrl_coach.teachers.noise import recording_oracle
from torchrl_coach.trainers.dagger import DAggerLearner
from torchrl_coach.trainers.hg_dagger import (
    INTERVENED_KEY,
    LEARNER_ACTION_KEY,
    HGDAggerUpdater,
    InterventionPolicy,
)


class Target(Oracle):
    """The oracle's action is whatever the step says (``"target"``)."""

    def action(self, td):
        return td["target"].clone()


def test_schedule_step_by_step():
    torch.manual_seed(0)
    policy = make_policy(3, 2, num_cells=[8])
    teacher = SimulatedTeacher(Target(), alpha=1.0, tau=0.0, epsilon=0.1, seed=0)
    acting = InterventionPolicy(
        policy, teacher, recording_oracle(teacher, [0]), action_spec=Bounded(-1.0, 1.0, (2,))
    )
    dataset = make_correction_buffer(100, batch_size=2)
    learner = DAggerLearner(policy, dataset, lr=1e-2, label_key="action")
    updater = HGDAggerUpdater(learner, buffer_sampling_rate=3)
    # per step t = 1..8: how far the oracle's action lies from the learner's (None: equal)
    offsets = [None, [2.0, -0.05], None, [0.0, -0.5], None, None, [3.0, 3.0], None]
    stored, updates = [], []
    for t, offset in enumerate(offsets, start=1):
        obs = torch.randn(3)
        with torch.no_grad():
            proposal = policy(TensorDict(observation=obs))["action"]
        target = proposal if offset is None else proposal + torch.tensor(offset)
        before = [p.detach().clone() for p in policy.parameters()]
        td = acting(TensorDict(observation=obs, target=target))
        # 1-2: the learner proposes; the teacher takes over where some |a* - a| > epsilon
        intervened = offset is not None
        assert bool(td[INTERVENED_KEY]) is intervened
        assert torch.equal(td[LEARNER_ACTION_KEY], proposal)
        executed = target.clamp(-1.0, 1.0) if intervened else proposal
        assert torch.equal(td["action"], executed)
        info = updater.step(td)
        # 3: an intervened step's (s_t, clip(a*_t)) joins D
        if intervened:
            stored.append((obs, executed))
        assert len(dataset) == len(stored)
        # 4: an update at an intervention or every b = 3 steps, once D holds a mini-batch of 2
        update = (intervened or t % 3 == 0) and len(stored) >= 2
        assert info == {"corrected": intervened, "policy_batch_update": int(update)}
        changed = any(not torch.equal(a, p) for a, p in zip(before, policy.parameters()))
        assert changed is update
        updates.append(update)
    assert updates == [False, False, False, True, False, True, True, False]
    data = dataset[: len(stored)]
    assert torch.equal(data["observation"], torch.stack([s for s, _ in stored]))
    assert torch.equal(data["action"], torch.stack([a for _, a in stored]))
    assert updater.counts == {"corrections": 3, "updates": 3}
    assert teacher.steps_seen == 8 and teacher.corrected_steps == 3
    assert set(updater.pop_losses()) == {"loss_bc"} and updater.pop_losses() == {}


def test_short_hg_dagger_run_with_a_noisy_teacher(tmp_path):
    train(
        tmp_path,
        "method=hg_dagger",
        "total_steps=600",
        "eval_interval=300",
        "eval_episodes=1",
        "teacher.noise.sign_flip=0.2",
    )
    evals = read_scalars(tmp_path, prefix="eval/")
    assert list(evals) == [300, 600]
    for step, row in evals.items():
        assert all(math.isfinite(v) for v in row.values())
        # every intervention is stored: D's size is the interventions so far
        assert 0 < row["cumulative_corrections"] == row["buffer_size"] <= step
        assert row["feedback_probability"] == 0.9 * math.exp(-1.5e-5 * step)
        assert "loss_bc" in row and 0.0 <= row["success_rate"] <= 1.0
        # sign flips make some of the teacher's actions point the wrong way
        assert 0 < row["teacher_wrong_corrections"] <= row["teacher_sign_flips"]
    episodes = read_scalars(tmp_path, prefix="episode/")
    assert all(0.0 <= r["feedback_rate"] <= 100.0 for r in episodes.values())
    policy, human_model, meta = load_policy(tmp_path)
    assert meta["method"] == "hg_dagger" and human_model is None


def test_the_teacher_hears_each_episode_start(tmp_path):
    from hydra import compose, initialize_config_dir
    from test_teacher_noise import CONFIGS

    from torchrl_coach.runs.experiment import build_run, make_collector

    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                "method=hg_dagger",
                "env.max_episode_steps=20",
                "teacher.noise.delay_steps=3",
            ],
        )
    run = build_run(cfg)
    resets = []
    reset = run.teacher.reset
    run.teacher.reset = lambda mask=None: (resets.append(run.teacher.teacher.t), reset(mask))
    collector = make_collector(run, 45)
    given = []
    for data in collector:
        given.append(bool(data[INTERVENED_KEY].any()))
        run.updater.step(data)
    collector.shutdown()
    # episodes of 20 steps start at teacher steps 0, 20 and 40; the delayed feedback of an
    # episode's last steps is dropped, so no intervention in any episode's first 3 steps
    assert resets == [0, 20, 40]
    assert not any(given[0:3] + given[20:23] + given[40:43])
    assert run.teacher.teacher.t == 45 and any(given)
