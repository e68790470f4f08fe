"""Teacher noise models (torchrl_coach/teachers/noise.py): each model against its definition,
seeded streams, checkpointed state, statistics and config checks."""

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from torchrl_coach import Oracle, SimulatedTeacher
from torchrl_coach.envs import make_env
from torchrl_coach.runs.experiment import (
    build_run,
    config_problems,
    make_simulated_teacher,
    restore_run_state,
    save_run_state,
)
from torchrl_coach.teachers.noise import (
    NOISE_SEED_OFFSET,
    NoisyTeacher,
    TeacherNoise,
    rotate,
    teacher_noise,
    with_noise,
)
from torchrl_coach.trainers.dagger import make_expert

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")


class Fixed(Oracle):
    def __init__(self, action):
        self.a = torch.tensor(action)

    def action(self, td):
        return self.a.expand_as(td["action"]).clone()


def perfect(oracle=(0.0, 0.0, 0.0, 0.0), seed=0):
    return SimulatedTeacher(Fixed(list(oracle)), alpha=1.0, tau=0.0, epsilon=0.1, seed=seed)


def step(action):
    return TensorDict(action=torch.tensor(action))


def test_no_noise_is_the_teacher_itself():
    teacher = perfect()
    assert with_noise(teacher, None, 0) is teacher
    assert with_noise(teacher, {"sign_flip": 0.0, "delay_steps": 0}, 0) is teacher
    assert isinstance(with_noise(perfect(), {"missed": 0.1}, 0), NoisyTeacher)


def test_sign_flip_negates_the_dimensions_its_stream_draws():
    p, seed, n = 0.3, 5, 200
    teacher = NoisyTeacher(perfect(), TeacherNoise(sign_flip=p), seed=seed)
    clean = perfect()
    # the stream of sign_flip, the third oracle-level model
    stream = torch.Generator().manual_seed(seed + 3 * NOISE_SEED_OFFSET)
    flips = 0
    for t in range(n):
        a = torch.linspace(-1, 1, 4) * (1 if t % 2 else -0.5)
        h, h_clean = teacher(step(a.tolist())), clean(step(a.tolist()))
        flip = torch.rand(4, generator=stream, dtype=torch.float64) < p
        assert torch.equal(h, torch.where(flip, -h_clean, h_clean))
        flips += int((flip & (h_clean != 0)).sum())
    metrics = teacher.noise_metrics()
    # a flipped non-zero correction is wrong; flips where the teacher is silent are not
    assert metrics["teacher_wrong_corrections"] == flips > 0
    assert teacher.corrected_steps == clean.corrected_steps  # flips keep |h|


def test_rotation_keeps_the_length_and_turns_by_the_angle():
    torch.manual_seed(0)
    d, z = torch.randn(500, 4, dtype=torch.float64), torch.randn(500, 4, dtype=torch.float64)
    for angle in (0.0, 30.0, 60.0, 90.0, 180.0):
        r = rotate(d, angle, z)
        assert torch.allclose(r.norm(dim=-1), d.norm(dim=-1), rtol=1e-12)
        cos = (r * d).sum(-1) / (r.norm(dim=-1) * d.norm(dim=-1))
        assert torch.allclose(cos, torch.full_like(cos, math.cos(math.radians(angle))), atol=1e-12)
        # the turn lies in the plane of d and z
        plane = torch.linalg.matrix_rank(torch.stack([d, z, r], dim=1))
        assert (plane <= 2).all()
    # 2-D: one of the two perpendiculars
    r = rotate(torch.tensor([[1.0, 0.0]], dtype=torch.float64), 90.0, torch.tensor([[0.3, -2.0]]))
    assert torch.allclose(r, torch.tensor([[0.0, -1.0]], dtype=torch.float64), atol=1e-15)
    assert rotate(torch.zeros(1, 4), 60.0, torch.randn(1, 4)).abs().max() == 0


def test_direction_error_changes_signs_as_the_rotation_says():
    seed, angle = 2, 60.0
    teacher = NoisyTeacher(
        perfect((0.5, -0.4, 0.3, 0.0)), TeacherNoise(direction_deg=angle), seed=seed
    )
    stream = torch.Generator().manual_seed(seed + 2 * NOISE_SEED_OFFSET)
    a = torch.tensor([0.0, 0.0, 0.0, 0.5])
    for _ in range(50):
        h = teacher(step(a.tolist()))
        z = torch.randn(4, generator=stream, dtype=torch.float64)
        d = rotate(torch.tensor([0.5, -0.4, 0.3, -0.5], dtype=torch.float64), angle, z)
        assert torch.equal(h, torch.where(d.abs() > 0.1, torch.sign(d), 0.0).float())
    assert teacher.noise_metrics()["teacher_wrong_corrections"] > 0


def test_missed_drops_whole_steps():
    teacher = NoisyTeacher(perfect(), TeacherNoise(missed=1.0), seed=0)
    for _ in range(10):
        assert teacher(step([0.5, 0.5, 0.0, 0.0])).abs().sum() == 0
    assert teacher.noise_metrics()["teacher_missed"] == 10
    assert teacher.teacher.corrected_steps == 10 and teacher.corrected_steps == 0
    half = NoisyTeacher(perfect(), TeacherNoise(missed=0.5), seed=1)
    given = sum(bool(half(step([0.5, 0.0, 0.0, 0.0])).any()) for _ in range(400))
    assert given + half.noise_metrics()["teacher_missed"] == 400
    assert 150 < given < 250  # binomial(400, 0.5): 5 standard deviations


def test_delay_gives_the_feedback_of_d_steps_earlier_and_forgets_it_at_reset():
    d = 3
    teacher = NoisyTeacher(perfect(), TeacherNoise(delay_steps=d), seed=0)
    actions = [[0.5 * (-1) ** t, 0.0, 0.2 * (t % 3 - 1), 0.0] for t in range(10)]
    clean = [perfect()(step(a)) for a in actions]
    given = [teacher(step(a)) for a in actions]
    for t in range(10):
        expected = clean[t - d] if t >= d else torch.zeros(4)
        assert torch.equal(given[t], expected)
    teacher.reset()
    assert all(teacher(step(a)).abs().sum() == 0 for a in actions[:d])


def test_batched_streams_match_single_runs():
    noise = TeacherNoise(sign_flip=0.2, direction_deg=30.0, missed=0.2, delay_steps=2)
    seeds = [3, 4]
    batched = NoisyTeacher(perfect(seed=seeds), noise, seed=seeds)
    singles = [NoisyTeacher(perfect(seed=s), noise, seed=s) for s in seeds]
    g = torch.Generator().manual_seed(0)
    for t in range(40):
        a = torch.rand(2, 4, generator=g) * 2 - 1
        h = batched(TensorDict(action=a, batch_size=[2]))
        for r, single in enumerate(singles):
            assert torch.equal(h[r], single(step(a[r].tolist())))
        if t == 20:  # an episode of run 1 ends
            batched.reset(torch.tensor([False, True]))
            singles[1].reset()
    for r, single in enumerate(singles):
        assert batched.noise_metrics(r) == single.noise_metrics()


def test_state_dict_continues_the_streams():
    noise = TeacherNoise(sign_flip=0.3, direction_deg=45.0, missed=0.3, delay_steps=2)
    a = [[0.5, -0.6, 0.3, 0.0], [-0.2, 0.4, -0.5, 0.9]]
    first = NoisyTeacher(perfect(), noise, seed=9)
    for t in range(15):
        first(step(a[t % 2]))
    state = first.state_dict()
    second = NoisyTeacher(perfect(), noise, seed=123)  # other streams until loaded
    second.load_state_dict(state)
    for t in range(15):
        assert torch.equal(first(step(a[t % 2])), second(step(a[t % 2])))
    assert first.noise_metrics() == second.noise_metrics()
    assert first.state_dict()["teacher"]["t"] == second.state_dict()["teacher"]["t"] == 30
    other = NoisyTeacher(perfect(), TeacherNoise(sign_flip=0.3), seed=0)
    with pytest.raises(ValueError, match="other noise settings"):
        other.load_state_dict(state)
    with pytest.raises(ValueError, match="no noise state"):
        second.load_state_dict(perfect().state_dict())


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("sign_flip", 1.5, r"teacher.noise.sign_flip=1.5: must lie in \[0, 1\]"),
        ("missed", -0.1, r"teacher.noise.missed=-0.1: must lie in \[0, 1\]"),
        (
            "direction_deg",
            200,
            r"teacher.noise.direction_deg=200: an angle in degrees, in \[0, 180\]",
        ),
        ("delay_steps", 1.5, r"teacher.noise.delay_steps=1.5: must be an integer >= 0"),
        ("action_std", -1.0, r"teacher.noise.action_std=-1.0: must be >= 0"),
        ("sign_flips", 0.1, r"teacher.noise.sign_flips: no such noise model; choose among"),
    ],
)
def test_config_checks_name_the_setting(key, value, message):
    with pytest.raises(ValueError, match=message):
        teacher_noise({key: value})
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose("train", overrides=[f"++teacher.noise.{key}={value}"])
    problems = config_problems(cfg)
    assert len(problems) == 1 and key in problems[0]


def test_dagger_takes_gaussian_noise_only():
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose("train", overrides=["method=dagger", "teacher.noise.sign_flip=0.1"])
        ok = compose("train", overrides=["method=dagger", "teacher.noise.action_std=0.1"])
    assert any("only teacher.noise.action_std applies" in p for p in config_problems(cfg))
    assert config_problems(ok) == []
    expert, clean = make_expert(ok), make_expert(compose_default())
    td = make_env("plate-slide", seed=0).reset()
    difference = expert.action(td) - clean.action(td)
    assert 0 < difference.abs().max() < 1.0  # sigma = 0.1: 10 standard deviations


def compose_default():
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose("train", overrides=["method=dagger"])


def test_the_recipes_teacher_carries_the_configured_noise():
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose(
            "train", overrides=["teacher.noise.missed=0.2", "teacher.noise.sign_flip=0.1"]
        )
        plain = compose("train")
    teacher = make_simulated_teacher(cfg, 0)
    assert isinstance(teacher, NoisyTeacher)
    assert teacher.noise == TeacherNoise(sign_flip=0.1, missed=0.2)
    assert isinstance(make_simulated_teacher(plain, 0), SimulatedTeacher)
    assert make_simulated_teacher(cfg, [0, 1]).probability() == pytest.approx(0.9)


def test_the_run_checkpoint_restores_the_noisy_teacher(tmp_path):
    noise = ["sign_flip=0.2", "direction_deg=30", "missed=0.2", "delay_steps=2", "action_std=0.1"]
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose("train", overrides=[f"teacher.noise.{n}" for n in noise])
    run = build_run(cfg)
    steps = run.env.rollout(30, run.policy)
    save_run_state(run, tmp_path, {"step": 30, "episode": 0})
    # a run restored from the checkpoint: the same feedback as the run that went on
    restored = build_run(cfg)
    restore_run_state(restored, tmp_path)
    for t in range(steps.numel()):
        assert torch.equal(run.teacher(steps[t]), restored.teacher(steps[t]))
    assert run.teacher.noise_metrics() == restored.teacher.noise_metrics()
    assert restored.teacher.teacher.t == run.teacher.teacher.t == 60
    assert run.teacher.noise_metrics()["teacher_wrong_corrections"] > 0
