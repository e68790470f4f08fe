"""The person-like simulated teacher (torchrl_coach/teachers/person_like.py) and teacher=person on
the KUKA tasks (torchrl_coach/envs/kuka/person_teacher.py)."""

import io
import math
import sys
from pathlib import Path

import forked
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_coach.envs.kuka.person_teacher import make_person_teacher, person_teacher_problems
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.tracking import read_scalars
from torchrl_coach.teachers import Oracle
from torchrl_coach.teachers.person_like import PersonLikeTeacher


class Offset(Oracle):
    """The strategy's action is the agent's plus the step's ``"offset"`` (the difference)."""

    def action(self, td):
        return td["action"] + td["offset"]


def step(teacher, offsets, batch=()):
    offsets = torch.as_tensor(offsets, dtype=torch.float32)
    td = TensorDict(action=torch.zeros_like(offsets), offset=offsets, batch_size=batch)
    return teacher(td)


def person(**settings):
    """A teacher that corrects every clearly wrong step at once (``alpha = 1``)."""
    kwargs = dict(alpha=1.0, tau=0.0, onset_threshold=0.3, release_threshold=0.1)
    return PersonLikeTeacher(Offset(), **{**kwargs, **settings})


def runs(signs):
    """``[(sign, length), ...]`` of the non-zero stretches of a 1-D sign sequence."""
    out, current, length = [], 0, 0
    for s in [*signs, 0]:
        if s == current and s != 0:
            length += 1
            continue
        if current != 0:
            out.append((current, length))
        current, length = s, 1
    return out


def test_a_correction_is_held_at_least_min_hold_steps_and_never_flips():
    gen = torch.Generator().manual_seed(1)
    teacher = person(min_hold_steps=6, seed=0)
    # the difference jumps around every step, the sign of a clearly wrong move too
    offsets = (torch.rand(3000, 2, generator=gen) * 2 - 1) * 0.8
    h = torch.stack([step(teacher, o) for o in offsets])
    for d in range(2):
        signs = [int(v) for v in h[:, d]]
        stretches = runs(signs)
        assert len(stretches) > 50
        # every stretch but one cut by the end of the stream is held >= 6 steps
        assert min(length for _, length in stretches[:-1]) >= 6
        # no chattering: a sign change always passes through a step without a correction
        assert all(a * b >= 0 for a, b in zip(signs, signs[1:]))
        # a correction held L steps goes on while L < 6, then exactly while still off that way
        length = 0
        for t in range(1, len(signs)):
            length = length + 1 if signs[t - 1] != 0 else 0
            if length == 0:
                continue
            if length < 6:
                assert signs[t] == signs[t - 1]
            else:
                off = signs[t - 1] * float(offsets[t, d]) > 0.1
                assert (signs[t] == signs[t - 1]) == off


def test_corrections_start_only_where_the_agent_is_clearly_wrong():
    gen = torch.Generator().manual_seed(2)
    teacher = person(min_hold_steps=3, seed=0)
    # within the onset threshold: never corrected, however often
    for o in (torch.rand(2000, 2, generator=gen) * 2 - 1) * 0.3:
        assert not step(teacher, o).any()
    # each correction starts at a step more than 0.3 off, in the direction of the difference
    offsets = (torch.rand(2000, 2, generator=gen) * 2 - 1) * 0.6
    previous = torch.zeros(2)
    starts = 0
    for o in offsets:
        h = step(teacher, o)
        onset = (previous == 0) & (h != 0)
        starts += int(onset.sum())
        assert (o[onset].abs() > 0.3).all()
        assert (h[onset] == torch.sign(o[onset])).all()
        previous = h
    assert starts > 100


def onset_counts(alpha, tau, n_steps, seed):
    """Onsets, and the sum and variance of their Bernoulli probabilities, on one dimension
    that is clearly wrong (free) at every other step and right (released) in between."""
    teacher = PersonLikeTeacher(
        Offset(),
        alpha=alpha,
        tau=tau,
        onset_threshold=0.3,
        release_threshold=0.1,
        min_hold_steps=1,
        seed=seed,
    )
    onsets, mean, var = 0, 0.0, 0.0
    for t in range(n_steps):
        if t % 2 == 0:
            p = teacher.probability()
            onsets += int(step(teacher, [0.5, 0.0])[0] != 0)
            mean, var = mean + p, var + p * (1 - p)
        else:
            assert not step(teacher, [0.0, 0.0]).any()  # a held correction ends here
    return onsets, mean, var


@pytest.mark.parametrize(
    "alpha, tau",
    [(0.3, 0.0), (0.9, 1.5e-5 * 20)],  # constant; the thesis' decay, 20x faster
)
def test_corrections_start_at_the_rate_p_h(alpha, tau):
    n_steps = 20000
    onsets, mean, var = onset_counts(alpha, tau, n_steps, seed=3)
    # a sum of 10000 independent Bernoulli draws: within 5 standard deviations of its mean
    # (a correct teacher fails this with probability below 1e-6)
    assert abs(onsets - mean) <= 5 * math.sqrt(var), (onsets, mean, var)


def test_dimensions_are_corrected_independently():
    teacher = person(min_hold_steps=2, seed=0)
    assert step(teacher, [0.5, 0.0]).tolist() == [1.0, 0.0]
    assert step(teacher, [0.0, -0.5]).tolist() == [1.0, -1.0]  # dim 0 held, dim 1 starts
    assert step(teacher, [0.0, -0.5]).tolist() == [0.0, -1.0]  # dim 0 released


def test_the_reaction_delay_shifts_the_corrections():
    gen = torch.Generator().manual_seed(5)
    offsets = (torch.rand(400, 2, generator=gen) * 2 - 1) * 0.8
    kwargs = dict(
        alpha=1.0, tau=0.0, onset_threshold=0.3, release_threshold=0.1, min_hold_steps=4, seed=0
    )
    plain, late = (
        PersonLikeTeacher(Offset(), **kwargs),
        PersonLikeTeacher(Offset(), delay_steps=5, **kwargs),
    )
    now = torch.stack([step(plain, o) for o in offsets])
    later = torch.stack([step(late, o) for o in offsets])
    assert not later[:5].any()
    assert torch.equal(later[5:], now[:-5])


def test_reset_ends_held_corrections_of_the_reset_runs_only():
    teacher = person(min_hold_steps=10, seed=[0, 1])
    assert step(teacher, [[0.5, 0.0], [0.5, 0.0]], batch=(2,)).tolist() == [[1, 0], [1, 0]]
    teacher.reset(torch.tensor([True, False]))
    # run 0 starts over (free, nothing wrong now), run 1 still holds its correction
    assert step(teacher, [[0.0, 0.0], [0.0, 0.0]], batch=(2,)).tolist() == [[0, 0], [1, 0]]


def test_batched_streams_see_what_they_see_alone():
    gen = torch.Generator().manual_seed(6)
    offsets = (torch.rand(300, 2, 2, generator=gen) * 2 - 1) * 0.8
    kwargs = dict(alpha=0.4, tau=0.0, onset_threshold=0.3, release_threshold=0.1, min_hold_steps=3)
    both = PersonLikeTeacher(Offset(), seed=[7, 8], **kwargs)
    alone = [PersonLikeTeacher(Offset(), seed=s, **kwargs) for s in (7, 8)]
    for o in offsets:
        h = step(both, o, batch=(2,))
        for r in range(2):
            assert torch.equal(h[r], step(alone[r], o[r]))


def test_checkpoint_round_trip_continues_identically():
    gen = torch.Generator().manual_seed(9)
    offsets = (torch.rand(600, 2, generator=gen) * 2 - 1) * 0.8
    kwargs = dict(
        alpha=0.5,
        tau=1e-3,
        onset_threshold=0.3,
        release_threshold=0.1,
        min_hold_steps=6,
        delay_steps=3,
    )
    teacher = PersonLikeTeacher(Offset(), seed=11, **kwargs)
    for o in offsets[:300]:
        step(teacher, o)
    assert teacher.sign.any() or teacher.history_valid.any()
    buf = io.BytesIO()
    torch.save(teacher.state_dict(), buf)
    buf.seek(0)
    restored = PersonLikeTeacher(Offset(), seed=0, **kwargs)  # another seed: overwritten
    restored.load_state_dict(torch.load(buf, weights_only=True))
    assert restored.t == 300 and restored.steps_seen == teacher.steps_seen
    for o in offsets[300:]:
        assert torch.equal(step(teacher, o), step(restored, o))
    assert restored.corrected_steps == teacher.corrected_steps


def test_a_foreign_or_mismatched_state_is_refused():
    kwargs = dict(alpha=0.5, tau=0.0, onset_threshold=0.3, release_threshold=0.1)
    teacher = PersonLikeTeacher(Offset(), seed=0, delay_steps=2, **kwargs)
    step(teacher, [0.5, 0.5])
    other = PersonLikeTeacher(Offset(), seed=0, delay_steps=0, **kwargs)
    with pytest.raises(ValueError, match="reaction delay of 2 steps"):
        other.load_state_dict(teacher.state_dict())
    simulated_state = {
        "steps_seen": 1,
        "corrected_steps": 0,
        "t": 1,
        "generators": [torch.Generator().get_state()],
    }
    with pytest.raises(ValueError, match="not saved by a PersonLikeTeacher"):
        other.load_state_dict(simulated_state)
    two = PersonLikeTeacher(Offset(), seed=[0, 1], **kwargs)
    with pytest.raises(ValueError, match="2 random streams"):
        other.load_state_dict(two.state_dict())


@pytest.mark.parametrize(
    "override, message",
    [
        ({"onset_threshold": -0.1}, "teacher.onset_threshold=-0.1"),
        ({"release_threshold": 0.5}, "teacher.release_threshold=0.5: must be <="),
        ({"min_hold_steps": 0}, "teacher.min_hold_steps=0: must be an integer >= 1"),
        ({"delay_steps": 1.5}, "teacher.delay_steps=1.5"),
        ({"alpha": 2.0}, "teacher.alpha=2.0"),
    ],
)
def test_bad_settings_are_named(override, message):
    teacher = OmegaConf.load("configs/teacher/person.yaml")
    cfg = OmegaConf.create({"env": {"name": "kuka-push-box"}, "teacher": teacher})
    cfg.teacher.update(override)
    problems = person_teacher_problems(cfg)
    assert any(message in p for p in problems), problems
    with pytest.raises(ValueError, match="invalid configuration"):
        make_person_teacher(cfg, 0)


def test_meta_world_tasks_are_refused():
    cfg = OmegaConf.create(
        {"env": {"name": "plate-slide"}, "teacher": OmegaConf.load("configs/teacher/person.yaml")}
    )
    assert any("KUKA" in p for p in person_teacher_problems(cfg))


# --- through the recipe -------------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]


def train(run_dir, *overrides):
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"hydra.run.dir={run_dir}"]
    proc = forked.run(
        [*cmd, "progress=false", *overrides], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_a_short_run_with_the_person_teacher_trains_saves_and_resumes(tmp_path):
    run_dir = tmp_path / "run"
    common = ("env=kuka_push_box", "teacher=person", "eval_interval=150", "eval_episodes=1")
    train(run_dir, *common, "total_steps=150")
    config = OmegaConf.load(run_dir / "config.yaml")
    assert config.teacher.kind == "person" and config.teacher.min_hold_steps == 6
    # the thesis' push-box settings are the task's defaults
    assert config.error_magnitude == 0.5 and config.buffer_size == 10000
    payload, _ = load_checkpoint(run_dir / "checkpoint.pt")
    state = payload["teacher"]
    assert state["t"] == 150 and state["hysteresis"]["sign"].shape == (1, 2)
    corrections = payload["updater"]["counts"]["corrections"]
    assert 0 < corrections <= 150 and state["corrected_steps"] == corrections
    train(tmp_path / "hydra", f"resume={run_dir}", "total_steps=300")
    payload, _ = load_checkpoint(run_dir / "checkpoint.pt")
    assert payload["teacher"]["t"] == 300 and payload["teacher"]["steps_seen"] == 300
    assert payload["updater"]["counts"]["corrections"] > corrections
    evals = read_scalars(run_dir, prefix="eval/")
    assert list(evals) == [150, 300]


def test_many_seeds_with_the_person_teacher(tmp_path):
    train(
        tmp_path,
        "env=kuka_park_box",
        "teacher=person",
        "num_seeds=2",
        "total_steps=100",
        "eval_interval=100",
        "eval_episodes=1",
    )
    config = OmegaConf.load(tmp_path / "config.yaml")
    assert config.error_magnitude == 0.3 and config.buffer_size == 10000
    for seed in (0, 1):
        row = read_scalars(tmp_path / f"seed_{seed}", prefix="eval/")[100]
        assert 0 < row["cumulative_corrections"] <= 100


def test_a_training_run_refuses_a_person_at_the_keyboard(tmp_path):
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"hydra.run.dir={tmp_path}"]
    proc = forked.run(
        [*cmd, "env=kuka_push_box", "teacher=keyboard"], capture_output=True, text=True
    )
    assert proc.returncode != 0
    assert "choose one of ['simulated', 'person']" in proc.stderr


def test_observation_norm_is_a_fixed_affine_map_of_the_thesis_observation():
    from torchrl_coach.envs import make_env
    from torchrl_coach.envs.kuka.env import (
        OBSERVATION_LOC,
        OBSERVATION_SCALE,
        observation_from_state,
    )

    raw, normed = (make_env("kuka-park-box", seed=3, observation_norm=v) for v in (False, True))
    td_raw, td_norm = raw.reset(), normed.reset()
    for t in range(20):
        # the same simulation: states equal bit for bit; the observation maps exactly
        assert torch.equal(td_raw["state"], td_norm["state"])
        state = td_norm["state"].numpy()
        expected = (observation_from_state(state) - OBSERVATION_LOC) / OBSERVATION_SCALE
        assert torch.equal(td_norm["observation"], torch.as_tensor(expected, dtype=torch.float32))
        assert torch.equal(
            td_raw["observation"],
            torch.as_tensor(observation_from_state(state), dtype=torch.float32),
        )
        action = torch.tensor([0.5, 1.0 if t % 3 else -1.0])
        td_raw = raw.step(td_raw.set("action", action))["next"]
        td_norm = normed.step(td_norm.set("action", action))["next"]
    with pytest.raises(ValueError, match="observation_norm must be true or false"):
        make_env("kuka-push-box", observation_norm="yes")


def test_observation_velocity_false_zeroes_only_the_velocities():
    from torchrl_coach.envs import make_env

    kwargs = {"seed": 3, "observation_norm": True}
    full = make_env("kuka-push-box", **kwargs)
    blind = make_env("kuka-push-box", observation_velocity=False, **kwargs)
    td_full, td_blind = full.reset(), blind.reset()
    moved = False
    for _ in range(10):
        action = torch.tensor([1.0, -0.5])
        td_full = full.step(td_full.set("action", action))["next"]
        td_blind = blind.step(td_blind.set("action", action))["next"]
        assert torch.equal(td_full["state"], td_blind["state"])  # the same simulation
        obs_full, obs_blind = td_full["observation"], td_blind["observation"]
        assert torch.equal(obs_blind[2:4], torch.zeros(2))
        assert torch.equal(obs_blind[[0, 1, 4, 5, 6]], obs_full[[0, 1, 4, 5, 6]])
        moved |= bool(obs_full[2:4].abs().max() > 0.05)  # the pusher moves at 0.2 m/s
    assert moved
    with pytest.raises(ValueError, match="observation_velocity must be true or false"):
        make_env("kuka-push-box", observation_velocity=1)


class Fixed(Oracle):
    def action(self, td):
        return torch.tensor([1.0, 0.5]).expand_as(td["action"])


def test_max_action_slows_the_strategy_down_keeping_its_direction():
    teacher = PersonLikeTeacher(
        Fixed(),
        alpha=1.0,
        tau=0.0,
        onset_threshold=0.3,
        release_threshold=0.1,
        min_hold_steps=1,
        max_action=0.6,
        seed=0,
    )
    act = lambda a: teacher(TensorDict(action=torch.tensor(a))).tolist()  # noqa: E731
    assert act([0.6, 0.3]) == [0.0, 0.0]  # the strategy is [0.6, 0.3]
    assert act([0.95, 0.3]) == [-1.0, 0.0]  # too fast for the slowed strategy
    assert act([0.6, 0.3]) == [0.0, 0.0]
    assert act([0.0, 0.3]) == [1.0, 0.0]
    with pytest.raises(ValueError, match="max_action=1.5"):
        PersonLikeTeacher(Fixed(), max_action=1.5)


def test_a_run_on_metres_does_not_resume_on_scaled_observations(tmp_path):
    run_dir = tmp_path / "run"
    common = ("env=kuka_push_box", "eval_interval=50", "eval_episodes=1")
    train(run_dir, *common, "total_steps=50", "env.env_kwargs.observation_norm=false")
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"hydra.run.dir={tmp_path / 'h'}"]
    config = (
        (run_dir / "config.yaml")
        .read_text()
        .replace("observation_norm: false", "observation_norm: true")
    )
    (run_dir / "config.yaml").write_text(config)
    proc = forked.run(
        [*cmd, "progress=false", f"resume={run_dir}", "total_steps=100"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode != 0
    assert "kuka-normalized" in proc.stderr and "refusing" in proc.stderr


@pytest.mark.parametrize(
    "recipe, env, e, k",
    [
        ("train.py", "kuka_push_box", 0.5, 10000),
        ("train.py", "kuka_park_box", 0.3, 10000),
        ("train.py", "plate_slide", 0.1, 15000),
        ("teach.py", "kuka_push_box", 0.5, 10000),
        ("teach.py", "kuka_park_box", 0.3, 10000),
    ],
)
def test_the_task_gives_the_thesis_e_and_k(recipe, env, e, k):
    # The recipe's own config (what `python recipes/<recipe> --cfg job --resolve` prints),
    # composed in this process.
    def job(*overrides):
        with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
            cfg = compose(recipe.removesuffix(".py"), overrides=[f"env={env}", *overrides])
        OmegaConf.resolve(cfg)
        return cfg

    cfg = job()
    assert (cfg.error_magnitude, cfg.buffer_size) == (e, k)
    cfg = job("error_magnitude=0.2", "buffer_size=500")  # an explicit value still wins
    assert (cfg.error_magnitude, cfg.buffer_size) == (0.2, 500)
