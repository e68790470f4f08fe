"""The thesis' KUKA box-pushing tasks (section 4.2) as a MuJoCo TorchRL environment.

The policy moves the pusher tip in the plane of the table; a damped-least-squares
Cartesian controller turns each command into joint targets for the arm's
servos. See ``docs/kuka.md`` for the full description.

Keys: ``"observation"`` (float32, 7 values), ``"state"`` (float64, 13 values,
for the oracles), ``"success"``, ``"reward"``, ``"done"``, ``"terminated"``
(success), ``"truncated"`` (time-out).

Observation (the thesis' 7 values; ``x`` is the table's long axis, ``y`` its width):

====  ==========================================================
0, 1  end effector minus box, along x and y [m]
2, 3  end-effector velocity along x and y [m/s] (mean over the last control period)
4, 5  box position along x and y [m] (world frame, robot base at the origin)
6     box yaw [rad], in [-pi/4, pi/4) (the box is square: its yaw is defined modulo 90 deg)
====  ==========================================================

State (``STATE_FIELDS``): the observation's quantities in absolute form plus
the goal, the pusher height and the box's velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from torchrl_coach.envs.kuka.controller import DifferentialIKController
from torchrl_coach.envs.kuka.model import (
    BOX_HALF_HEIGHT,
    PARK_SLOT_Y,
    PUSH_HEIGHT,
    TASKS,
    build_mjcf,
)
from torchrl_coach.envs.specs import set_task_specs

#: Control period [s] (20 Hz) and physics steps per control step (MuJoCo timestep 5 ms).
CONTROL_DT = 0.05
N_SUBSTEPS = 10
#: Largest pusher displacement one action commands, per axis [m] (action 1 -> 1 cm per step,
#: i.e. at most 0.2 m/s).
ACTION_SCALE = 0.01
#: The pusher's commanded position is kept in this rectangle (x_min, x_max, y_min, y_max) and
#: within these distances of the base axis, where the arm is well away from singularities.
WORKSPACE = (-0.34, 0.34, 0.30, 0.70)
REACH = (0.32, 0.70)

STATE_FIELDS: tuple[str, ...] = (
    "ee_x",
    "ee_y",
    "ee_vx",
    "ee_vy",
    "box_x",
    "box_y",
    "box_yaw",
    "goal_x",
    "goal_y",
    "ee_z",
    "box_vx",
    "box_vy",
    "box_wz",
)
STATE_INDEX = {name: i for i, name in enumerate(STATE_FIELDS)}
OBSERVATION_FIELDS: tuple[str, ...] = (
    "ee_minus_box_x",
    "ee_minus_box_y",
    "ee_vx",
    "ee_vy",
    "box_x",
    "box_y",
    "box_yaw",
)


@dataclass(frozen=True)
class TaskConfig:
    """Everything that differs between the two tasks."""

    goal: tuple[float, float]
    #: Pusher-tip start position (x, y); the arm's home posture is solved for it.
    ee_home: tuple[float, float]
    #: Box start: centre (x, y) +- half-range (x, y), yaw +- half-range [rad].
    box_center: tuple[float, float]
    box_range: tuple[float, float]
    yaw_range: float
    #: Time-out in control steps (the thesis' mean episode lengths at 20 Hz).
    max_episode_steps: int


TASK_CONFIGS: dict[str, TaskConfig] = {
    # Push the box from the left side of the table to the cross, 0.34 m to 0.40 m away.
    "kuka-push-box": TaskConfig(
        goal=(0.18, 0.50),
        ee_home=(-0.32, 0.50),
        box_center=(-0.19, 0.50),
        box_range=(0.03, 0.04),
        yaw_range=math.radians(15.0),
        max_episode_steps=400,  # 20 s
    ),
    # Push the box away from the robot until it faces the slot, then into the slot along +x.
    "kuka-park-box": TaskConfig(
        goal=(0.23, PARK_SLOT_Y),
        ee_home=(0.0, 0.37),
        box_center=(0.0, 0.475),
        box_range=(0.015, 0.015),
        yaw_range=math.radians(6.0),
        max_episode_steps=720,  # 36 s
    ),
}

#: kuka-push-box succeeds when the box centre is this close to the goal [m].
PUSH_SUCCESS_RADIUS = 0.03
#: kuka-park-box succeeds when the box rests between the walls: centre within this region,
#: yaw within this bound and planar speed under this limit.
PARK_SUCCESS_X = (0.20, 0.30)
PARK_SUCCESS_DY = 0.03
PARK_SUCCESS_YAW = math.radians(15.0)
PARK_REST_SPEED = 0.05

#: Disturbance: a push that sets the box moving at this speed [m/s] in a random direction
#: and spinning at up to this yaw rate [rad/s], at a random step within this window (the box
#: then slides 1 cm to 5 cm before friction stops it).
DISTURBANCE_SPEED = (0.3, 0.6)
DISTURBANCE_SPIN = 3.0
DISTURBANCE_STEPS = (20, 160)

RENDER_MODES = (None, "rgb_array")


def wrap_quarter_turn(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle modulo 90 deg, in [-pi/4, pi/4): the yaw of a square box."""
    return (angle + math.pi / 4) % (math.pi / 2) - math.pi / 4


def yaw_of_quaternion(quat: np.ndarray) -> float:
    """Rotation about the world z axis of a (w, x, y, z) quaternion."""
    w, x, y, z = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


#: ``observation_norm=True``: the observation is ``(observation - loc) / scale``: pusher-box
#: offsets in units of 2 cm, the box position in units of 0.1 m around the table's middle, its
#: yaw in units of 0.1 rad. The raw offsets span about 1e-2 m around the contact, which a
#: default-initialised MLP barely resolves: behaviour cloning of the push-box oracle reached
#: 0/10 successes from raw observations and 8/10 from standardised ones (docs/kuka.md). The
#: velocities stay in m/s (at most 0.2): the velocity of step t is nearly the action of step
#: t - 1, and a policy that resolves it well learns to repeat its last action (a correction's
#: target a + e h is then mostly the previous action), which showed as bang-bang oscillation.
OBSERVATION_LOC = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.55, 0.0])
OBSERVATION_SCALE = np.array([0.02, 0.02, 1.0, 1.0, 0.1, 0.1, 0.1])


def observation_from_state(state: np.ndarray) -> np.ndarray:
    """The thesis' 7-value observation from the 13-value state (any leading batch shape)."""
    s = STATE_INDEX
    return np.stack(
        [
            state[..., s["ee_x"]] - state[..., s["box_x"]],
            state[..., s["ee_y"]] - state[..., s["box_y"]],
            state[..., s["ee_vx"]],
            state[..., s["ee_vy"]],
            state[..., s["box_x"]],
            state[..., s["box_y"]],
            state[..., s["box_yaw"]],
        ],
        axis=-1,
    )


def is_success(task: str, state: np.ndarray) -> bool:
    """The task's success test on one 13-value state."""
    s = STATE_INDEX
    box = state[[s["box_x"], s["box_y"]]]
    if task == "kuka-push-box":
        goal = state[[s["goal_x"], s["goal_y"]]]
        return bool(np.linalg.norm(box - goal) < PUSH_SUCCESS_RADIUS)
    speed = math.hypot(state[s["box_vx"]], state[s["box_vy"]])
    return bool(
        PARK_SUCCESS_X[0] <= box[0] <= PARK_SUCCESS_X[1]
        and abs(box[1] - PARK_SLOT_Y) <= PARK_SUCCESS_DY
        and abs(state[s["box_yaw"]]) <= PARK_SUCCESS_YAW
        and speed < PARK_REST_SPEED
    )


class KukaBoxEnv(EnvBase):
    """A simulated KUKA LBR iiwa 7 pushing a box on a table (thesis section 4.2).

    Args:
        task: ``"kuka-push-box"`` or ``"kuka-park-box"``.
        seed: seeds the box's start pose and the disturbances.
        render_mode: ``"rgb_array"`` to allow :meth:`render`.
        max_episode_steps: time-out in control steps (20 Hz); default 400 (20 s) for
            push-box, 720 (36 s) for park-box.
        disturbance: probability, per episode, of one random push on the box (``True`` = 1).
        action_scale: pusher displacement [m] commanded by an action of 1.
        render_size: (height, width) of rendered frames.
        camera: MJCF camera for :meth:`render` (``"overview"`` or ``"top"``).
        observation: only the thesis' layout exists; ``None`` or ``"relative"`` (what the
            recipe passes for every task) select it.
        observation_norm: ``True``: each observation field is shifted and scaled to the
            task's scale (:data:`OBSERVATION_LOC`, :data:`OBSERVATION_SCALE`), as the recipe's
            KUKA configs do; ``False`` (default): the thesis' values in metres, m/s, rad.
        observation_velocity: ``False``: the two end-effector velocities (indices 2 and 3)
            read 0, so the policy cannot take the last motion as a cue (the layout, and the
            oracles' ``"state"``, are unchanged); ``True`` (default): the thesis' observation.
        device: torch device of the returned tensors.
    """

    def __init__(
        self,
        task: str,
        *,
        seed: int | None = None,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        disturbance: float | bool = 0.0,
        action_scale: float = ACTION_SCALE,
        render_size: tuple[int, int] = (480, 640),
        camera: str = "overview",
        observation: str | None = None,
        observation_norm: bool = False,
        observation_velocity: bool = True,
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        if task not in TASKS:
            raise ValueError(f"unknown KUKA task {task!r}; choose one of {list(TASKS)}.")
        if observation not in (None, "relative"):
            raise ValueError(
                f"{task} has a single observation layout (the thesis' 7 values); "
                f"observation={observation!r} is not available (use None or 'relative')."
            )
        if render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode must be one of {list(RENDER_MODES)}, got {render_mode!r}."
            )
        if not isinstance(observation_norm, bool):
            raise ValueError(f"observation_norm must be true or false, got {observation_norm!r}.")
        if not isinstance(observation_velocity, bool):
            raise ValueError(
                f"observation_velocity must be true or false, got {observation_velocity!r}."
            )
        self.observation_velocity = observation_velocity
        # A fixed affine map inside the env rather than TorchRL's ObservationNorm: wrapped in
        # the recipe's TransformedEnv, an env that is itself transformed gets unwrapped (with
        # a warning), and every maker of this env (recipe, batched seeds, teaching) gets it.
        self.observation_norm = observation_norm
        self.task = task
        self.config = TASK_CONFIGS[task]
        if max_episode_steps is None:
            max_episode_steps = self.config.max_episode_steps
        if isinstance(max_episode_steps, bool) or int(max_episode_steps) != max_episode_steps:
            raise ValueError(f"max_episode_steps must be an integer, got {max_episode_steps!r}.")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}.")
        self.max_episode_steps = int(max_episode_steps)
        p = float(disturbance)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"disturbance is a probability per episode, in [0, 1]; got {p}.")
        self.disturbance = p
        if not 0.0 < action_scale <= 0.05:
            raise ValueError(f"action_scale must be in (0, 0.05] m per step, got {action_scale}.")
        self.action_scale = float(action_scale)
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.camera = camera

        self.model = mujoco.MjModel.from_xml_string(build_mjcf(task, self.config.goal))
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, render_size[0])
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, render_size[1])
        if camera not in ("overview", "top"):
            raise ValueError(f"camera must be 'overview' or 'top', got {camera!r}.")
        self.data = mujoco.MjData(self.model)
        self._tip = self.model.site("pusher_tip").id
        box_joint = self.model.joint("box_joint")
        self._box_qpos = int(box_joint.qposadr[0])
        self._box_qvel = int(box_joint.dofadr[0])
        self._box_body = self.model.body("box").id
        self._goal = np.array(self.config.goal)

        # Home posture: the arm folded over the table with the flange pointing down and the
        # pusher tip at the task's start position (solved once from a hand-picked seed).
        seed_q = np.deg2rad([90.0, 45.0, 0.0, -90.0, 0.0, 45.0, 0.0])
        self.controller = DifferentialIKController(self.model, "pusher_tip", seed_q)
        self.controller.reset(seed_q)  # flange pointing straight down at this seed
        home = np.array([*self.config.ee_home, PUSH_HEIGHT])
        # No null-space terms here: with damping they bias the solution by ~0.1 mm.
        gains = self.controller.null_gain, self.controller.limit_gain
        self.controller.null_gain = self.controller.limit_gain = 0.0
        for _ in range(60):
            self.controller.solve(home)
        self.controller.null_gain, self.controller.limit_gain = gains
        if self.controller.tracking_error(home) > 1e-5:
            raise RuntimeError(f"{task}: the home posture could not be solved.")
        self.q_home = self.controller.q_target.copy()
        self.controller.q_home = self.q_home.copy()
        self._orientation = self.controller.orientation.copy()
        # Position servos: force = kp (ctrl - q) - kv qdot, stored as biasprm = (0, -kp, -kv).
        self._lead = self.model.actuator_biasprm[:, 2] / self.model.actuator_biasprm[:, 1]
        self._ctrl_lo, self._ctrl_hi = self.model.actuator_ctrlrange.T.copy()

        self._rng = np.random.default_rng(seed)
        self._renderer: mujoco.Renderer | None = None
        self._t = 0
        self._prev_ee = home[:2].copy()
        self._ee_vel = np.zeros(2)
        self._disturb_at = -1
        self._disturb_kick = np.zeros(3)

        set_task_specs(self, observation_dim=7, state_dim=len(STATE_FIELDS), action_dim=2)
        if seed is not None:
            self.set_seed(seed)

    # --- simulation ------------------------------------------------------------------------------
    @property
    def ee_position(self) -> np.ndarray:
        """Pusher-tip position (3,) in the world frame."""
        return self.data.site_xpos[self._tip].copy()

    @property
    def box_pose(self) -> tuple[np.ndarray, float]:
        """Box centre (x, y) and raw yaw in (-pi, pi]."""
        qpos = self.data.qpos[self._box_qpos : self._box_qpos + 7]
        return qpos[:2].copy(), yaw_of_quaternion(qpos[3:7])

    def set_box_pose(self, xy: tuple[float, float], yaw: float = 0.0) -> None:
        """Place the box at rest on the table (for tests and hand-made scenes)."""
        qpos = self.data.qpos
        a = self._box_qpos
        qpos[a : a + 3] = (xy[0], xy[1], BOX_HALF_HEIGHT)
        qpos[a + 3 : a + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        self.data.qvel[self._box_qvel : self._box_qvel + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _state(self) -> np.ndarray:
        ee = self.data.site_xpos[self._tip]
        box_xy, yaw = self.box_pose
        v = self.data.qvel[self._box_qvel : self._box_qvel + 6]
        return np.array(
            [
                ee[0],
                ee[1],
                self._ee_vel[0],
                self._ee_vel[1],
                box_xy[0],
                box_xy[1],
                wrap_quarter_turn(yaw),
                self._goal[0],
                self._goal[1],
                ee[2],
                v[0],
                v[1],
                v[5],
            ]
        )

    def _command(self, action: np.ndarray) -> np.ndarray:
        """Pusher-tip target: current position + scaled delta, held height, kept reachable."""
        ee = self.data.site_xpos[self._tip]
        xy = ee[:2] + self.action_scale * action
        x0, x1, y0, y1 = WORKSPACE
        xy = np.array([min(max(xy[0], x0), x1), min(max(xy[1], y0), y1)])
        r = math.hypot(xy[0], xy[1])
        if not REACH[0] <= r <= REACH[1]:
            xy *= min(max(r, REACH[0]), REACH[1]) / max(r, 1e-9)
        return np.array([xy[0], xy[1], PUSH_HEIGHT])

    def _observation(self, state: np.ndarray) -> np.ndarray:
        obs = observation_from_state(state)
        if not self.observation_velocity:
            obs[..., 2:4] = 0.0  # observation_from_state returns a fresh array
        return (obs - OBSERVATION_LOC) / OBSERVATION_SCALE if self.observation_norm else obs

    def _td(self, state: np.ndarray, success: bool) -> dict[str, torch.Tensor]:
        return {
            "observation": torch.as_tensor(self._observation(state), dtype=torch.float32),
            "state": torch.as_tensor(state, dtype=torch.float64),
            "success": torch.tensor([success]),
        }

    # --- EnvBase API ---------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        m, d, cfg = self.model, self.data, self.config
        mujoco.mj_resetData(m, d)
        d.qpos[self.controller.qpos_adr] = self.q_home
        d.ctrl[:] = self.q_home
        self.controller.reset(self.q_home, orientation=self._orientation)
        offset = self._rng.uniform(-1.0, 1.0, size=3)
        box_xy = np.array(cfg.box_center) + offset[:2] * np.array(cfg.box_range)
        self.set_box_pose(tuple(box_xy), float(offset[2] * cfg.yaw_range))
        # Draw the disturbance now, so the episode is fixed by the seed alone.
        self._disturb_at = -1
        if self.disturbance > 0.0 and self._rng.uniform() < self.disturbance:
            hi = max(DISTURBANCE_STEPS[0] + 1, min(DISTURBANCE_STEPS[1], self.max_episode_steps))
            self._disturb_at = int(self._rng.integers(DISTURBANCE_STEPS[0], hi))
            angle = self._rng.uniform(-math.pi, math.pi)
            speed = self._rng.uniform(*DISTURBANCE_SPEED)
            spin = self._rng.uniform(-DISTURBANCE_SPIN, DISTURBANCE_SPIN)
            self._disturb_kick = np.array([speed * math.cos(angle), speed * math.sin(angle), spin])
        self._t = 0
        self._prev_ee = d.site_xpos[self._tip, :2].copy()
        self._ee_vel = np.zeros(2)
        state = self._state()
        out = self._td(state, False)
        false = torch.zeros(1, dtype=torch.bool)
        out.update(done=false, terminated=false.clone(), truncated=false.clone())
        return TensorDict(out, batch_size=[], device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if tuple(action.shape) != (2,):
            raise ValueError(
                f"{self.task}: action must have shape (2,) (pusher dx, dy), "
                f"got {tuple(action.shape)}."
            )
        a = action.detach().cpu().numpy().astype(np.float64)
        if not np.isfinite(a).all():
            raise ValueError(f"{self.task}: action is not finite ({a}); the step was not taken.")
        m, d = self.model, self.data
        q_prev = self.controller.q_target.copy()
        q_target = self.controller.solve(self._command(np.clip(a, -1.0, 1.0)))
        # Velocity feed-forward: a position servo's damping (kv * qdot) makes it lag a moving
        # target by kv/kp * qdot; shifting the set-point by that much removes the lag.
        qd = (q_target - q_prev) / CONTROL_DT
        d.ctrl[:] = np.clip(q_target + self._lead * qd, self._ctrl_lo, self._ctrl_hi)
        if self._t == self._disturb_at:
            v = self._box_qvel
            d.qvel[v : v + 2] += self._disturb_kick[:2]
            d.qvel[v + 5] += self._disturb_kick[2]
        mujoco.mj_step(m, d, nstep=N_SUBSTEPS)
        if not np.isfinite(d.qpos).all():  # a physics blow-up must not pass silently
            raise RuntimeError(f"{self.task}: the simulation diverged at step {self._t}.")
        self._t += 1
        ee = d.site_xpos[self._tip, :2]
        self._ee_vel = (ee - self._prev_ee) / CONTROL_DT
        self._prev_ee = ee.copy()
        state = self._state()
        success = is_success(self.task, state)
        truncated = self._t >= self.max_episode_steps and not success
        box = state[[STATE_INDEX["box_x"], STATE_INDEX["box_y"]]]
        out = self._td(state, success)
        out.update(
            # Not used by COACH (the teacher's corrections drive learning); a dense progress
            # signal for logging: minus the box's distance to the goal [m].
            reward=torch.tensor([-float(np.linalg.norm(box - self._goal))], dtype=torch.float32),
            terminated=torch.tensor([success]),
            truncated=torch.tensor([truncated]),
            done=torch.tensor([success or truncated]),
        )
        return TensorDict(out, batch_size=[], device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    # --- rendering ----------------------------------------------------------------------------
    def render(self) -> np.ndarray:
        """An RGB frame (H, W, 3) of the scene; needs ``render_mode="rgb_array"``.

        Without a display MuJoCo renders through OSMesa: set ``MUJOCO_GL=osmesa`` (before
        ``mujoco`` is first imported) and install Debian's ``libosmesa6``.
        """
        if self.render_mode != "rgb_array":
            raise RuntimeError(
                f"{self.task}: render() needs render_mode='rgb_array' (got {self.render_mode!r})."
            )
        if self._renderer is None:
            h, w = self.render_size
            self._renderer = mujoco.Renderer(self.model, height=h, width=w)
        self._renderer.update_scene(self.data, camera=self.camera)
        return self._renderer.render().copy()

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None
        finally:
            super().close(raise_if_closed=raise_if_closed)


__all__ = [
    "ACTION_SCALE",
    "CONTROL_DT",
    "N_SUBSTEPS",
    "OBSERVATION_FIELDS",
    "STATE_FIELDS",
    "STATE_INDEX",
    "TASK_CONFIGS",
    "KukaBoxEnv",
    "TaskConfig",
    "is_success",
    "observation_from_state",
    "wrap_quarter_turn",
]
