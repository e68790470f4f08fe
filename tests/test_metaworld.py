import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_coach.envs import make_env, make_oracle, task_family
from torchrl_coach.envs.metaworld import MetaWorldEnv

TASKS = ["plate-slide", "drawer-open", "button-press-topdown"]


@pytest.mark.parametrize("observation, dim", [("relative", 6), ("absolute", 9)])
def test_observation_layout(observation, dim):
    env = make_env("plate-slide", observation=observation, seed=0)
    check_env_specs(env)
    td = env.reset()
    state = td["state"].numpy()
    ee, obj, goal = state[0:3], state[4:7], state[36:39]
    expected = (
        np.concatenate([obj - ee, goal - obj])
        if observation == "relative"
        else np.concatenate([ee, obj, goal])
    )
    assert td["observation"].shape == (dim,) and td["observation"].dtype == torch.float32
    assert np.allclose(td["observation"].numpy(), expected, atol=1e-6)
    assert np.abs(goal).sum() > 0  # the goal is observable


# Section 4.1.2: what each task draws at an episode's start. The end effector (and
# plate-slide's puck) start at one position; the varying position is uniform over an axis-
# aligned box whose sides give the thesis' area: 0.2 m x 0.05 m = 0.01 m2 (plate-slide's
# goal), a 0.2 m length (drawer-open's drawer), 0.2 m x 0.1 m = 0.02 m2 (the button).
START_DRAWS = {
    "plate-slide": (("ee", "obj"), "goal", (0.2, 0.05, 0.0)),
    "drawer-open": (("ee",), "obj", (0.2, 0.0, 0.0)),
    "button-press-topdown": (("ee",), "obj", (0.2, 0.1, 0.0)),
}
STATE_SLICES = {"ee": slice(0, 3), "obj": slice(4, 7), "goal": slice(36, 39)}


@pytest.mark.parametrize("task", TASKS)
def test_episode_starts_are_drawn_as_the_thesis_describes(task):
    fixed, varying, sides = START_DRAWS[task]
    env = make_env(task, seed=0)
    starts = np.stack([env.reset()["state"].numpy() for _ in range(60)])
    for name in fixed:
        assert np.ptp(starts[:, STATE_SLICES[name]], axis=0).max() < 1e-6, name
    span = np.ptp(starts[:, STATE_SLICES[varying]], axis=0)
    # Within the box (to MuJoCo's settling of the object, < 2 mm) and filling it: the range of
    # 60 uniform draws covers less than 80 % of a side with probability about 60 * 0.8**59 =
    # 1e-4 per side, so a narrower or wider draw than the thesis' fails here.
    assert np.all(span <= np.asarray(sides) + 2e-3), span
    for side, got in zip(sides, span):
        if side > 0:
            assert got >= 0.8 * side, span


@pytest.mark.parametrize("task", TASKS)
def test_oracle_solves_task_and_episode_ends_on_success(task):
    env = make_env(task, seed=1)
    oracle = make_oracle(task)
    td = env.reset()
    steps = 0
    while True:
        td["action"] = oracle.action(td)
        td = env.step(td)
        steps += 1
        if td["next", "done"]:
            break
        td = td["next"]
    assert td["next", "success"].item() and td["next", "terminated"].item()
    assert not td["next", "truncated"].item()
    assert steps < 500


def test_time_limit_and_new_goal_per_episode():
    env = make_env("plate-slide", seed=3, max_episode_steps=20)
    rollout = env.rollout(100, break_when_any_done=False)  # random actions: no success
    done = rollout["next", "done"].squeeze(-1)
    assert done.nonzero().squeeze(-1).tolist()[:2] == [19, 39]
    assert rollout["next", "truncated"].squeeze(-1)[19]
    goals = [env.reset()["state"][36:39] for _ in range(3)]
    assert not torch.allclose(goals[0], goals[1]) and not torch.allclose(goals[1], goals[2])


def test_same_seed_same_episode():
    a, b = make_env("drawer-open", seed=7), make_env("drawer-open", seed=7)
    torch.manual_seed(0)
    ra = a.rollout(30)
    torch.manual_seed(0)
    rb = b.rollout(30)
    assert torch.equal(ra["next", "state"], rb["next", "state"])


def test_aliases_and_unknown_task():
    assert MetaWorldEnv("plate-slide-v2").task == "plate-slide"
    assert MetaWorldEnv("button_press_topdown-v3").task == "button-press-topdown"
    with pytest.raises(ValueError, match="choose one of"):
        task_family("plate-slide-side")
    with pytest.raises(ValueError, match="observation"):
        make_env("plate-slide", observation="pixels")


def test_bad_action_is_refused_without_stepping():
    env = make_env("plate-slide", seed=0)
    td = env.reset()
    before = env._env.data.qpos.copy()
    for bad in (torch.full((4,), float("nan")), torch.zeros(3)):
        td["action"] = bad
        with pytest.raises(ValueError, match="action"):
            env.step(td)
    assert np.array_equal(env._env.data.qpos, before)
    td["action"] = torch.zeros(4)
    env.step(td)  # still usable


def _stock_metaworld(task: str, seed: int):
    """Meta-World's env as MetaWorldEnv builds it, with Meta-World's own reset."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    from torchrl_coach.envs.metaworld import METAWORLD_TASKS

    cls = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{METAWORLD_TASKS[task][0]}-goal-observable"]
    env = cls(seed=seed)
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    env.seed(seed)
    return env


def _simulation(env) -> dict[str, np.ndarray]:
    data, model = env.data, env.model
    return {
        "qpos": data.qpos, "qvel": data.qvel, "act": data.act, "time": np.array(data.time),
        "qacc_warmstart": data.qacc_warmstart, "mocap_pos": data.mocap_pos,
        "mocap_quat": data.mocap_quat, "body_pos": model.body_pos, "site_pos": model.site_pos,
        "rng": np.array(env.np_random.bit_generator.state["state"]["state"]),
    }  # fmt: skip


@pytest.mark.parametrize("task", TASKS)
def test_lean_reset_is_metaworlds_reset_bit_for_bit(task):
    """Resets from the states random-length episodes end in: every state, the simulator's
    data, the model's edits and the env's generator equal Meta-World's own reset's."""
    lean, stock = MetaWorldEnv(task, seed=3), _stock_metaworld(task, 3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        np.testing.assert_array_equal(lean.raw_reset(), stock.reset()[0])
        for key, value in _simulation(stock).items():
            np.testing.assert_array_equal(_simulation(lean._env)[key], value, err_msg=key)
        for _ in range(rng.integers(0, 40)):
            action = rng.uniform(-1, 1, 4)
            np.testing.assert_array_equal(lean.raw_step(action)[0], stock.step(action)[0])


def test_lean_reset_skips_the_discarded_hand_reset(monkeypatch):
    lean, stock = MetaWorldEnv("plate-slide", seed=0), _stock_metaworld("plate-slide", 0)
    substeps = {"lean": 0, "stock": 0}
    for name, env in (("lean", lean._env), ("stock", stock)):
        simulate = env.do_simulation

        def counting(ctrl, n_frames, name=name, simulate=simulate):
            substeps[name] += n_frames
            simulate(ctrl, n_frames)

        monkeypatch.setattr(env, "do_simulation", counting)
    lean.raw_reset()
    stock.reset()
    # Meta-World's reset: two hand resets of 50 x 5 substeps; the lean one keeps the second
    assert substeps == {"lean": 250, "stock": 500}
    # reset_model called on its own (not from reset) makes its hand reset
    lean._env.reset_model()
    assert substeps["lean"] == 500


def test_puck_quaternion_is_scipys_bit_for_bit():
    """plate-slide's quaternion: rotations take the unchecked conversion and match the
    checked one; near-rotations (repaired by scipy) and reflections (refused) take scipy's
    checked call."""
    import mujoco
    from scipy.spatial.transform import Rotation

    from torchrl_coach.envs.metaworld_lean import _proper_rotation

    env = MetaWorldEnv("plate-slide", seed=0)._env
    stock = type(env)._get_quat_objects
    xmat = env.data.geom("puck").xmat
    rng = np.random.default_rng(0)
    from_mujoco = []
    for quat in rng.normal(size=(100, 4)):
        matrix = np.empty(9)
        mujoco.mju_quat2Mat(matrix, quat / np.linalg.norm(quat))
        from_mujoco.append(matrix.reshape(3, 3))
    rotations = [*from_mujoco, *Rotation.random(100, rng=1).as_matrix()]
    assert all(map(_proper_rotation, rotations))
    near = [m + rng.normal(0, 1e-9, (3, 3)) for m in rotations[:20]]
    assert not any(map(_proper_rotation, near))
    for matrix in rotations + near:
        xmat[:] = matrix.ravel()
        np.testing.assert_array_equal(env._get_quat_objects(), stock(env))
    for bad in (-np.eye(3), np.full((3, 3), np.nan)):
        xmat[:] = bad.ravel()
        assert not _proper_rotation(bad)
        with pytest.raises(ValueError), np.errstate(invalid="ignore"):
            stock(env)
        with pytest.raises(ValueError), np.errstate(invalid="ignore"):
            env._get_quat_objects()


def test_puck_quaternion_takes_the_unchecked_conversion_in_episodes():
    from torchrl_coach.envs.metaworld_lean import _proper_rotation

    env = MetaWorldEnv("plate-slide", seed=0)
    env.raw_reset()
    rng = np.random.default_rng(0)
    for _ in range(300):
        env.raw_step(rng.uniform(-1, 1, 4))
        assert _proper_rotation(env._env.data.geom("puck").xmat.reshape(3, 3))


@pytest.mark.parametrize("task", TASKS)
def test_lean_methods_are_installed_on_the_instance(task):
    """The comparisons above run through the lean methods, and the class keeps its own."""
    env = MetaWorldEnv(task, seed=0)._env
    lean = {"reset", "reset_model", "_get_curr_obs_combined_no_goal"}
    if task == "plate-slide":
        lean.add("_get_quat_objects")
    assert lean <= set(vars(env))
    assert not lean & set(vars(_stock_metaworld(task, 0)))
