"""The simulated KUKA LBR iiwa 7 box-pushing tasks (thesis section 4.2)."""

from __future__ import annotations

import ctypes.util
import math
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_coach.envs import make_env, make_oracle
from torchrl_coach.envs.kuka import make_kuka_env, make_kuka_oracle
from torchrl_coach.envs.kuka.controller import rotation_error
from torchrl_coach.envs.kuka.env import (
    ACTION_SCALE,
    CONTROL_DT,
    REACH,
    STATE_FIELDS,
    STATE_INDEX,
    WORKSPACE,
    KukaBoxEnv,
    is_success,
)
from torchrl_coach.envs.kuka.model import (
    BASE_HEIGHT,
    BOX_HALF,
    FLANGE_HEIGHT,
    JOINT_LIMITS,
    JOINT_NAMES,
    PARK_SLOT_Y,
    PUSH_HEIGHT,
    PUSHER_RADIUS,
    build_mjcf,
    dh_forward_kinematics,
)
from torchrl_coach.envs.kuka.oracles import CONTACT_DISTANCE as CONTACT
from torchrl_coach.envs.kuka.oracles import (
    STRATEGIES,
    PusherGains,
    SmoothGains,
    SmoothParkBoxOracle,
    pusher_target,
    smooth_pusher_velocity,
)
from torchrl_coach.teachers.simulated import SimulatedTeacher

TASKS = ("kuka-push-box", "kuka-park-box")
S = STATE_INDEX


def _step(env: KukaBoxEnv, td: TensorDict, action) -> TensorDict:
    td["action"] = torch.as_tensor(np.asarray(action), dtype=torch.float32)
    return env.step(td)["next"]


# --- model -----------------------------------------------------------------------------------
def test_forward_kinematics_matches_dh_model() -> None:
    model = mujoco.MjModel.from_xml_string(build_mjcf("kuka-push-box", (0.0, 0.5)))
    data = mujoco.MjData(model)
    flange = model.site("flange").id
    rng = np.random.default_rng(0)
    configs = [np.zeros(7), np.deg2rad([90, 45, 0, -90, 0, 45, 0]), JOINT_LIMITS * 0.99]
    configs += [rng.uniform(-JOINT_LIMITS, JOINT_LIMITS) for _ in range(20)]
    base = np.array([0.0, 0.0, BASE_HEIGHT])
    for q in configs:
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        ref = dh_forward_kinematics(q)
        np.testing.assert_allclose(data.site_xpos[flange] - base, ref[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.site_xmat[flange].reshape(3, 3), ref[:3, :3], atol=1e-9)
    # Straight up at zero: 0.34 + 0.40 + 0.40 + 0.126.
    assert FLANGE_HEIGHT == pytest.approx(1.266)
    np.testing.assert_allclose(dh_forward_kinematics(np.zeros(7))[:3, 3], [0, 0, 1.266], atol=1e-12)


def test_joints_have_the_published_limits() -> None:
    model = mujoco.MjModel.from_xml_string(build_mjcf("kuka-park-box", (0.2, 0.6)))
    deg = [170, 120, 170, 120, 170, 120, 175]
    for name, limit in zip(JOINT_NAMES, deg):
        joint = model.joint(name)
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        np.testing.assert_allclose(joint.range, np.deg2rad([-limit, limit]), atol=1e-6)
        assert model.jnt_limited[joint.id]
    # No meshes: the robot is built from primitives only.
    assert model.nmesh == 0


def test_scene_has_the_park_box_obstacles_and_a_realistic_box() -> None:
    push = mujoco.MjModel.from_xml_string(build_mjcf("kuka-push-box", (0.2, 0.5)))
    park = mujoco.MjModel.from_xml_string(build_mjcf("kuka-park-box", (0.2, 0.6)))
    for name in ("wall_low", "wall_high", "pink_box"):
        park.geom(name)
        with pytest.raises(KeyError):
            push.geom(name)
    box = park.body("box")
    assert 0.5 <= box.mass[0] <= 1.0
    size = park.geom("box").size
    assert 0.1 <= 2 * size[0] <= 0.2 and 0.1 <= 2 * size[1] <= 0.2
    assert 0.3 <= park.geom("box").friction[0] <= 0.5


# --- control ---------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_controller_tracks_a_path_within_tolerance(task: str) -> None:
    """A circle at 0.1 m/s: tip within 5 mm of the path and of its height, flange within 1 deg."""
    env = KukaBoxEnv(task, seed=0, max_episode_steps=1000)
    td = env.reset()
    env.set_box_pose((0.5, 0.9))  # off the table's working area, out of the way
    home, radius = env.ee_position[:2].copy(), 0.1
    # Start on the circle at the home position, speeding up to 1 rad/s over 2 s.
    angle0 = math.pi if task == "kuka-push-box" else -math.pi / 2
    center = home - radius * np.array([math.cos(angle0), math.sin(angle0)])
    xy_err, z_err, rot_err = [], [], []
    for k in range(160):
        t = (k + 1) * CONTROL_DT
        theta = t * t / 4 if t < 2 else t - 1
        ref = center + radius * np.array([math.cos(angle0 - theta), math.sin(angle0 - theta)])
        td = _step(env, td, np.clip((ref - env.ee_position[:2]) / ACTION_SCALE, -1, 1))
        xy_err.append(np.linalg.norm(env.ee_position[:2] - ref))
        z_err.append(abs(env.ee_position[2] - PUSH_HEIGHT))
        rot = env.data.site_xmat[env.model.site("pusher_tip").id].reshape(3, 3)
        rot_err.append(np.linalg.norm(rotation_error(rot, env.controller.orientation)))
    assert max(xy_err) < 0.005
    assert max(z_err) < 0.005
    assert math.degrees(math.asin(min(1.0, max(rot_err)))) < 1.0


@pytest.mark.parametrize("task", TASKS)
def test_arm_stays_in_joint_limits_and_workspace(task: str) -> None:
    """Full-speed bang-bang moves into every edge of the workspace."""
    env = KukaBoxEnv(task, seed=1, max_episode_steps=1000)
    td = env.reset()
    env.set_box_pose((0.5, 0.9))
    rng = np.random.default_rng(1)
    lo = np.array([env.model.jnt_range[env.model.joint(j).id][0] for j in JOINT_NAMES])
    action = np.ones(2)
    for k in range(500):
        if k % 15 == 0:
            action = rng.choice([-1.0, 1.0], size=2)
        td = _step(env, td, action)
        q = env.data.qpos[:7]
        assert np.all(np.abs(q) < JOINT_LIMITS) and np.all(q > lo)
        x, y, z = env.ee_position
        r = math.hypot(x, y)
        assert WORKSPACE[0] - 0.015 < x < WORKSPACE[1] + 0.015
        assert WORKSPACE[2] - 0.015 < y < WORKSPACE[3] + 0.015
        assert REACH[0] - 0.015 < r < REACH[1] + 0.015
        assert abs(z - PUSH_HEIGHT) < 0.01


# --- observation, success, episodes ----------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_specs(task: str) -> None:
    env = make_kuka_env(task, seed=0)
    check_env_specs(env)
    assert env.action_spec.shape == (2,)
    assert env.observation_spec["observation"].shape == (7,)
    assert env.observation_spec["state"].shape == (len(STATE_FIELDS),)


@pytest.mark.parametrize("task", TASKS)
def test_observation_layout_and_bounds(task: str) -> None:
    env = make_kuka_env(task, seed=3)
    td = env.reset()
    np.testing.assert_array_equal(td["observation"][2:4].numpy(), [0.0, 0.0])
    rng = np.random.default_rng(3)
    for _ in range(60):
        prev = env.ee_position[:2].copy()
        td = _step(env, td, rng.uniform(-1, 1, size=2))
        obs, state = td["observation"].numpy(), td["state"].numpy()
        assert obs.dtype == np.float32 and obs.shape == (7,)
        ee = env.ee_position
        box, yaw = env.box_pose
        np.testing.assert_allclose(obs[0:2], ee[:2] - box, atol=1e-6)
        np.testing.assert_allclose(obs[2:4], (ee[:2] - prev) / CONTROL_DT, atol=1e-5)
        np.testing.assert_allclose(obs[4:6], box, atol=1e-6)
        # Yaw modulo a quarter turn (the box is square), same rotation as the raw one.
        assert -math.pi / 4 <= obs[6] < math.pi / 4 + 1e-6
        assert (
            abs(math.sin(2 * (obs[6] - yaw))) < 1e-5
            and abs(math.cos(4 * (obs[6] - yaw)) - 1) < 1e-5
        )
        assert np.all(np.abs(obs[2:4]) < 0.35)  # the command moves at most 0.2 m/s per axis
        assert np.all(np.abs(obs[0:2]) < 1.0)
        assert -0.6 < box[0] < 0.6 and 0.15 < box[1] < 0.95  # on the table
        np.testing.assert_allclose(state[[S["goal_x"], S["goal_y"]]], env.config.goal)


def _success_after_placing(env: KukaBoxEnv, xy, yaw=0.0) -> bool:
    td = env.reset()
    env.set_box_pose(xy, yaw)
    td = _step(env, td, [0.0, 0.0])
    assert bool(td["terminated"]) == bool(td["success"])
    assert bool(td["done"]) == bool(td["success"])
    return bool(td["success"])


def test_push_box_success_detection() -> None:
    env = make_kuka_env("kuka-push-box", seed=0)
    goal = np.array(env.config.goal)
    assert _success_after_placing(env, tuple(goal))
    assert _success_after_placing(env, tuple(goal + [0.02, 0.0]), yaw=0.5)
    assert not _success_after_placing(env, tuple(goal + [0.0, 0.04]))
    assert not _success_after_placing(env, tuple(goal - [0.1, 0.0]))
    td = env.reset()
    assert not bool(td["success"])


def test_park_box_success_detection() -> None:
    env = make_kuka_env("kuka-park-box", seed=0)
    assert _success_after_placing(env, (0.23, PARK_SLOT_Y))
    assert _success_after_placing(env, (0.27, PARK_SLOT_Y + 0.01))
    assert not _success_after_placing(env, (0.12, PARK_SLOT_Y))  # half out of the slot
    assert not _success_after_placing(env, (0.0, PARK_SLOT_Y))  # facing it only
    # The pure function on a hand-written state.
    state = np.zeros(len(STATE_FIELDS))
    state[[S["box_x"], S["box_y"]]] = (0.25, PARK_SLOT_Y)
    assert is_success("kuka-park-box", state)
    state[S["box_vx"]] = 0.2  # still sliding: not resting
    assert not is_success("kuka-park-box", state)
    state[S["box_vx"]] = 0.0
    state[S["box_yaw"]] = math.radians(30)
    assert not is_success("kuka-park-box", state)


@pytest.mark.parametrize(("task", "seconds"), [("kuka-push-box", 20.0), ("kuka-park-box", 36.0)])
def test_time_outs(task: str, seconds: float) -> None:
    assert make_kuka_env(task).max_episode_steps * CONTROL_DT == pytest.approx(seconds)
    env = make_kuka_env(task, seed=0, max_episode_steps=5)
    rollout = env.rollout(10, policy=lambda td: td.set("action", torch.zeros(2)))
    assert rollout.shape == (5,)
    assert bool(rollout[-1]["next", "truncated"]) and not bool(rollout[-1]["next", "terminated"])
    assert not rollout[:-1]["next", "done"].any()


def test_push_box_start_is_random_within_the_documented_range() -> None:
    env = make_kuka_env("kuka-push-box", seed=0)
    cfg = env.config
    starts = []
    for _ in range(30):
        state = env.reset()["state"].numpy()
        starts.append(state[[S["box_x"], S["box_y"]]])
        assert abs(state[S["box_yaw"]]) <= cfg.yaw_range + 1e-9
    starts = np.array(starts)
    assert np.all(np.abs(starts - cfg.box_center) <= np.array(cfg.box_range) + 1e-9)
    assert np.all(starts.std(axis=0) > 0.3 * np.array(cfg.box_range))


def test_disturbance_pushes_the_box() -> None:
    for p, moves in ((0.0, False), (1.0, True)):
        env = make_kuka_env("kuka-push-box", seed=5, disturbance=p)
        td = env.reset()
        start = env.box_pose[0]
        for _ in range(170):  # past the disturbance window, the pusher standing still
            td = _step(env, td, [0.0, 0.0])
        assert bool(np.linalg.norm(env.box_pose[0] - start) > 0.01) == moves


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_episode(task: str) -> None:
    def episode(seed: int) -> torch.Tensor:
        env = make_kuka_env(task, seed=seed, disturbance=1.0, max_episode_steps=60)
        oracle = make_kuka_oracle(task)
        rollout = env.rollout(60, policy=lambda td: td.set("action", oracle.action(td)))
        return rollout["next", "state"]

    a, b, c = episode(11), episode(11), episode(12)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert a.shape != c.shape or not torch.equal(a, c)


@pytest.mark.parametrize(
    "bad",
    [
        torch.zeros(3),
        torch.zeros(1, 2),
        torch.tensor([math.nan, 0.0]),
        torch.tensor([0.0, math.inf]),
    ],
)
def test_bad_action_is_rejected_without_touching_the_simulation(bad: torch.Tensor) -> None:
    env, twin = make_kuka_env("kuka-push-box", seed=4), make_kuka_env("kuka-push-box", seed=4)
    td, td_twin = env.reset(), twin.reset()
    td, td_twin = _step(env, td, [0.5, 0.1]), _step(twin, td_twin, [0.5, 0.1])
    qpos, ctrl, t = env.data.qpos.copy(), env.data.ctrl.copy(), env._t
    with pytest.raises(ValueError, match="action"):
        env.step(td.clone().set("action", bad))
    np.testing.assert_array_equal(env.data.qpos, qpos)
    np.testing.assert_array_equal(env.data.ctrl, ctrl)
    assert env._t == t
    # The next valid step is exactly the one of an env that never saw the bad action.
    torch.testing.assert_close(
        _step(env, td, [0.3, -0.2])["state"],
        _step(twin, td_twin, [0.3, -0.2])["state"],
        rtol=0,
        atol=0,
    )


# --- oracles ---------------------------------------------------------------------------------
@pytest.mark.parametrize("strategy", sorted(STRATEGIES))
@pytest.mark.parametrize("task", TASKS)
def test_oracle_succeeds_on_20_seeded_episodes(task: str, strategy: str) -> None:
    env = make_kuka_env(task, seed=0)
    oracle = make_kuka_oracle(task, strategy)
    successes = 0
    for seed in range(20):
        env.set_seed(seed)
        oracle.reset()
        rollout = env.rollout(
            env.max_episode_steps, policy=lambda td: td.set("action", oracle.action(td))
        )
        actions = rollout["action"]
        assert actions.abs().max() <= 1.0
        successes += bool(rollout[-1]["next", "success"])
    assert successes >= 18, f"{task}: the oracle succeeded in {successes}/20 episodes"


def _smooth_lipschitz_bound(g: SmoothGains, r_min: float) -> float:
    """A bound on how fast :func:`smooth_pusher_velocity` changes per metre of pusher motion
    [1/s], from its gains (box, yaw and goal fixed; the pusher at least ``r_min`` from the
    box centre, at most 150 deg round it, the box farther than ``stop_radius`` from its goal).

    A smoothstep over ``[lo, hi]`` changes by at most ``1.5 / (hi - lo)`` per unit; the angle
    round the box by ``1 / r`` per metre; each component below is Lipschitz, so their sum
    bounds the norm.
    """
    d_aligned = 1.5 / (g.align[1] - g.align[0])  # per metre of sideways error
    d_blend = 1.5 / math.radians(g.behind_deg[1] - g.behind_deg[0]) / r_min
    hold_max = g.move_speed
    forward = d_aligned * (g.push_speed + hold_max) + g.stage_gain
    slide = g.lateral_gain + d_aligned * (g.max_slide_free - g.max_slide)
    around = g.move_speed / r_min + g.radial_gain + g.max_radial / r_min
    behind_norm = math.hypot(max(g.push_speed, hold_max), g.max_slide_free)
    around_norm = math.hypot(g.move_speed, g.max_radial)
    return forward + slide + around + d_blend * (behind_norm + around_norm)


def test_smooth_strategy_is_continuous_where_the_reactive_one_jumps() -> None:
    """Moving the pusher by 2 mm changes the smooth strategy's velocity by at most the
    bound its gains imply; the reactive controller's jumps between modes break that bound."""
    gains, rng = SmoothGains(), np.random.default_rng(0)
    r_min = BOX_HALF + PUSHER_RADIUS
    bound = _smooth_lipschitz_bound(gains, r_min)
    step = 2e-3
    reactive_jumps = 0
    for _ in range(3000):
        box = np.array([rng.uniform(-0.1, 0.1), rng.uniform(0.45, 0.6)])
        heading = rng.uniform(-math.pi, math.pi)
        goal = box + rng.uniform(0.05, 0.4) * np.array([math.cos(heading), math.sin(heading)])
        yaw = rng.uniform(-0.4, 0.4)
        # the pusher round the box, measured from straight behind it (as the strategy does)
        psi, r = rng.uniform(-math.radians(150), math.radians(150)), rng.uniform(r_min, 0.2)
        behind = -np.array([math.cos(heading), math.sin(heading)])
        side = np.array([-behind[1], behind[0]])
        ee = box + r * (math.cos(psi) * behind - math.sin(psi) * side)
        moved = ee + step * np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), math.sin(a)])
        v0 = smooth_pusher_velocity(ee, box, yaw, goal, gains)
        v1 = smooth_pusher_velocity(moved, box, yaw, goal, gains)
        # float64 arithmetic on values of order 1: rounding is far below 1e-9
        assert np.linalg.norm(v1 - v0) <= bound * step + 1e-9
        jump = (pusher_target(moved, box, yaw, goal, PusherGains()) - moved) - (
            pusher_target(ee, box, yaw, goal, PusherGains()) - ee
        )
        reactive_jumps += np.linalg.norm(jump / CONTROL_DT) > bound * step + 1e-9
    assert reactive_jumps > 30, reactive_jumps


def _park_state(box_y: float, rel: tuple[float, float]) -> np.ndarray:
    state = np.zeros(len(S))
    state[S["box_x"]], state[S["box_y"]] = 0.0, box_y
    state[S["ee_x"]], state[S["ee_y"]] = rel[0], box_y + rel[1]
    state[S["goal_x"]], state[S["goal_y"]] = 0.23, PARK_SLOT_Y
    return state


def test_smooth_park_phase_holds_while_the_pusher_goes_round() -> None:
    oracle = make_kuka_oracle("kuka-park-box", "smooth")
    below, left = (0.0, -CONTACT), (-CONTACT - 0.02, 0.0)
    # far below the row: phase 1 wherever the pusher is
    assert oracle.phase(_park_state(PARK_SLOT_Y - 0.05, below)) == 1
    assert oracle.phase(_park_state(PARK_SLOT_Y - 0.05, left)) == 1
    # 2 cm short of the row: still pushing from below, but a pusher on its way round keeps
    # phase 2 (the reactive oracle would send it back below the box)
    assert oracle.phase(_park_state(PARK_SLOT_Y - 0.02, below)) == 1
    assert oracle.phase(_park_state(PARK_SLOT_Y - 0.02, left)) == 2
    assert make_kuka_oracle("kuka-park-box").phase(_park_state(PARK_SLOT_Y - 0.02, left)) == 1
    # on the row: phase 2
    assert oracle.phase(_park_state(PARK_SLOT_Y - 0.005, below)) == 2
    # phase 1 pushes at full speed right up to the phase change (no creeping up to it)
    v = oracle.velocity(_park_state(PARK_SLOT_Y - 0.009, below))
    assert v[1] == pytest.approx(SmoothGains().push_speed, rel=0.05)


def _constant_policy(action: torch.Tensor):
    return lambda td: td.set("action", action)


def test_push_box_needs_a_reactive_pusher() -> None:
    """Pushing at constant velocity towards the goal loses the box (thesis Figure 4.4)."""
    env = make_kuka_env("kuka-push-box", seed=0)
    for seed in range(4):
        env.set_seed(seed)
        td = env.reset()
        s = td["state"].numpy()
        d = s[[S["goal_x"], S["goal_y"]]] - s[[S["box_x"], S["box_y"]]]
        action = torch.as_tensor(0.6 * d / np.linalg.norm(d), dtype=torch.float32)
        rollout = env.rollout(env.max_episode_steps, policy=_constant_policy(action))
        assert not rollout["next", "success"].any()


def test_oracle_plugs_into_the_simulated_teacher_and_handles_batches() -> None:
    env = make_env("kuka_push_box", seed=0)
    oracle = make_oracle("kuka_push_box")
    teacher = SimulatedTeacher(oracle, alpha=1.0, tau=0.0, epsilon=0.1, seed=0)
    td = env.reset().set("action", torch.tensor([-1.0, 1.0]))
    h = teacher(td)
    assert h.shape == (2,) and set(h.tolist()) <= {-1.0, 0.0, 1.0}
    batch = TensorDict(
        state=td["state"].expand(3, 4, -1), action=torch.zeros(3, 4, 2), batch_size=[3, 4]
    )
    actions = oracle.action(batch)
    assert actions.shape == (3, 4, 2)
    torch.testing.assert_close(actions[1, 2], oracle.action(td))


# --- construction ----------------------------------------------------------------------------
def test_registry_and_argument_checks() -> None:
    assert isinstance(make_env("kuka-park-box", max_episode_steps=50), KukaBoxEnv)
    with pytest.raises(TypeError, match="disturbanse"):
        make_kuka_env("kuka-push-box", disturbanse=0.5)
    with pytest.raises(TypeError, match="gain"):
        make_kuka_oracle("kuka-push-box", gain=2.0)
    with pytest.raises(TypeError, match="gain"):
        make_kuka_oracle("kuka-push-box", "smooth", gain=2.0)
    with pytest.raises(
        ValueError, match=r"strategy='smoth': choose one of \['reactive', 'smooth'\]"
    ):
        make_oracle("kuka-park-box", strategy="smoth")
    with pytest.raises(ValueError, match="one scripted policy"):
        make_oracle("plate-slide", strategy="smooth")
    assert isinstance(make_oracle("kuka_park_box", strategy="smooth"), SmoothParkBoxOracle)
    with pytest.raises(ValueError, match="observation"):
        make_kuka_env("kuka-push-box", observation="absolute")
    make_kuka_env("kuka-push-box", observation="relative")
    with pytest.raises(ValueError, match="kuka-push-box"):
        make_kuka_env("kuka-pull-box")
    with pytest.raises(ValueError, match="disturbance"):
        make_kuka_env("kuka-push-box", disturbance=1.5)
    with pytest.raises(ValueError, match="render_mode"):
        make_kuka_env("kuka-push-box", render_mode="human")
    with pytest.raises(ValueError, match="max_episode_steps"):
        make_kuka_env("kuka-push-box", max_episode_steps=0)
    with pytest.raises(RuntimeError, match="render_mode"):
        make_kuka_env("kuka-push-box").render()


_RENDER_SCRIPT = """
import numpy as np
from torchrl_coach.envs.kuka import make_kuka_env
env = make_kuka_env("kuka-park-box", seed=0, render_mode="rgb_array", render_size=(120, 160))
env.reset()
frame = env.render()
assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8, (frame.shape, frame.dtype)
assert frame.std() > 10, "a blank frame"
print("ok")
"""


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is None, reason="libosmesa6 not installed")
def test_offscreen_render_with_osmesa() -> None:
    # A fresh interpreter: MuJoCo picks its GL back-end when it is first imported.
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    out = subprocess.run(
        [sys.executable, "-c", _RENDER_SCRIPT], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-2000:]
