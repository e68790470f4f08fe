"""Scripted teachers of the KUKA tasks, so that BD-COACH can be trained without a person.

Both read the environment's ``"state"`` (see :data:`~torchrl_coach.envs.kuka.env.STATE_FIELDS`)
and are stateless: everything they decide follows from the current state.

:class:`PushBoxOracle` is a reactive pusher-slider controller. In the frame of
the line from the box to its goal (``u`` along it, ``n`` across it) it keeps
the pusher behind the box on that line and pushes; to correct the box's yaw it
shifts the contact point sideways (pushing off-centre turns the box), and when
the pusher has slid too far off its contact point it backs off, realigns and
pushes again: the back-and-forth motion the learnt policy shows in the thesis
(section 4.2.1). :class:`ParkBoxOracle` runs the same pusher in the two phases of
section 4.2.2: away from the robot until the box faces the slot, then, from
the box's other side (reached through the lane by the pink box's corner),
into the slot.

The ``smooth`` strategy (:class:`SmoothPushBoxOracle`, :class:`SmoothParkBoxOracle`) follows
the same plan with the few long moves of a person: its command is a continuous function of
the state wherever the task allows one (see :func:`smooth_pusher_velocity`), it never slows
to a crawl short of where it stops, and the park-box phase it is in does not hinge on a box
sitting at the phase boundary. That is what a network imitating it needs: the reactive
controller's switches at 5-15 mm thresholds, and its speeds that fade towards zero, leave the
learnt policy stalled wherever it averages two modes (docs/kuka.md, *Two strategies*).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_coach.envs.kuka.env import (
    ACTION_SCALE,
    CONTROL_DT,
    STATE_INDEX,
    TASK_CONFIGS,
    wrap_quarter_turn,
)
from torchrl_coach.envs.kuka.model import BOX_HALF, PARK_SLOT_Y, PUSHER_RADIUS
from torchrl_coach.envs.oracle_action import check_oracle_action, shape_oracle_action
from torchrl_coach.teachers.simulated import Oracle

_S = STATE_INDEX
#: Pusher centre to box centre when touching the middle of a face [m].
CONTACT_DISTANCE = BOX_HALF + PUSHER_RADIUS


@dataclass
class PusherGains:
    """Tuning of the reactive pusher (lengths in metres, speeds in m/s)."""

    push_speed: float = 0.12
    #: The push slows down to ``slow_gain * distance`` per second near the goal.
    slow_gain: float = 2.0
    move_speed: float = 0.2
    #: Where the pusher waits behind the box before it goes in, beyond contact.
    stage_gap: float = 0.025
    #: Contact offset per radian of yaw error, and its largest value.
    yaw_gain: float = 0.06
    max_offset: float = 0.02
    #: Largest sideways slip of the pusher from its contact point before it backs off.
    align_tolerance: float = 0.015
    #: Largest sideways error with which the pusher moves in from the staging point.
    approach_tolerance: float = 0.005
    #: While pushing, the fraction of the sideways error corrected per step, and its limit [m].
    lateral_gain: float = 0.3
    max_slide: float = 0.002
    #: The push stops this close to the goal.
    stop_radius: float = 0.004


def pusher_target(
    ee: np.ndarray,
    box: np.ndarray,
    yaw: float,
    goal: np.ndarray,
    gains: PusherGains,
    *,
    remaining: float | None = None,
) -> np.ndarray:
    """Where the pusher should go next (x, y) to push ``box`` towards ``goal``.

    Args:
        ee: pusher position (x, y).
        box: box centre (x, y).
        yaw: box yaw modulo 90 deg.
        goal: where the box centre should go (the push aims at it).
        gains: the tuning.
        remaining: how far the box still has to go, when that is not its distance to
            ``goal`` (to aim at a far point but stop early).

    Returns:
        The next pusher position, at most one control step away at the task's speeds.
    """
    to_goal = goal - box
    norm = float(np.hypot(*to_goal))
    dist = norm if remaining is None else remaining
    if dist < gains.stop_radius:
        return ee.copy()
    u = to_goal / norm
    n = np.array([-u[1], u[0]])
    rel = ee - box
    s, lat = float(rel @ u), float(rel @ n)
    # The face the pusher works on is the one facing -u; its misalignment with the push.
    yaw_err = float(wrap_quarter_turn(yaw - math.atan2(u[1], u[0])))
    # Pushing at +o along n turns the box by -o: offset the contact to turn the yaw error away.
    offset = float(np.clip(gains.yaw_gain * yaw_err, -gains.max_offset, gains.max_offset))
    stage = CONTACT_DISTANCE + gains.stage_gap
    move = gains.move_speed * CONTROL_DT
    # How far the box's corners reach towards the pusher's lane (it may be turned).
    reach = BOX_HALF * (abs(math.cos(yaw_err)) + abs(math.sin(yaw_err))) + PUSHER_RADIUS

    # Going in needs a tight alignment; once touching the box, a looser one keeps the push on
    # (the contact point wanders as the box turns).
    touching = s >= -CONTACT_DISTANCE - 0.006
    tolerance = gains.align_tolerance if touching else gains.approach_tolerance
    if -stage - 0.03 <= s <= -0.5 * BOX_HALF and abs(lat - offset) <= tolerance:
        # Behind the box and on the contact line: push, steering back onto the line.
        # The sideways correction is rate-limited: sliding fast across the face would drag the
        # box sideways by friction.
        speed = min(gains.push_speed, gains.slow_gain * dist)
        slide = float(
            np.clip(gains.lateral_gain * (offset - lat), -gains.max_slide, gains.max_slide)
        )
        return ee + u * speed * CONTROL_DT + n * slide
    if s <= -stage + 0.01:
        # Clear behind the box but off the line: go to the staging point.
        return _step_towards(ee, box - u * stage + n * offset, move)
    if s < 0.0 or abs(lat) >= reach + 0.01:
        # Behind the box but off its contact point (the box turned or slid away), or beside
        # it with room to pass: back off along -u, away from it, and realign from there.
        return ee - u * move
    # Next to the box (beside or in front): first step out sideways, away from it.
    side = 1.0 if lat >= 0.0 else -1.0
    return ee + n * side * move


def _step_towards(ee: np.ndarray, target: np.ndarray, max_step: float) -> np.ndarray:
    d = target - ee
    norm = float(np.hypot(*d))
    return target if norm <= max_step else ee + d * (max_step / norm)


def _positions(state: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Pusher (x, y), box (x, y), box yaw and goal (x, y) of one state."""
    return (
        state[[_S["ee_x"], _S["ee_y"]]],
        state[[_S["box_x"], _S["box_y"]]],
        float(state[_S["box_yaw"]]),
        state[[_S["goal_x"], _S["goal_y"]]],
    )


class _KukaOracle(Oracle):
    """Shared plumbing: read the state, compute a pusher target, turn it into an action.

    ``oracle_action`` (``raw``, ``clipped``, ``normalized``; see
    :mod:`torchrl_coach.envs.oracle_action`) is accepted for the same teacher setting as the
    Meta-World oracles. :func:`pusher_target` moves at most one control step at the task's
    speeds, at most ``ACTION_SCALE`` per axis, so with the default gains and ``action_scale`` the
    command lies in ``[-1, 1]`` and the three settings compare the same action (to rounding).
    """

    #: The tuning ``self.gains`` is made from.
    gains_class: type = PusherGains

    def __init__(
        self,
        action_scale: float = ACTION_SCALE,
        state_key: str = "state",
        oracle_action: str = "raw",
    ) -> None:
        if not action_scale > 0.0:
            raise ValueError(f"action_scale must be > 0, got {action_scale}.")
        self.action_scale = float(action_scale)
        self.state_key = state_key
        self.oracle_action = check_oracle_action(oracle_action)
        self.gains = self.gains_class()

    def target(self, state: np.ndarray) -> np.ndarray:
        """Next pusher position (x, y) for one state."""
        raise NotImplementedError

    def action_from_state(self, state: np.ndarray) -> np.ndarray:
        """The action (2,) for one 13-value state, shaped as ``oracle_action`` says."""
        ee = state[[_S["ee_x"], _S["ee_y"]]]
        return shape_oracle_action(
            (self.target(state) - ee) / self.action_scale, self.oracle_action
        )

    def action(self, tensordict: TensorDictBase) -> torch.Tensor:
        state = tensordict.get(self.state_key).detach().cpu().numpy()
        flat = state.reshape(-1, state.shape[-1])
        actions = np.stack([self.action_from_state(s) for s in flat]).astype(np.float32)
        return torch.from_numpy(actions.reshape(*state.shape[:-1], 2))


class PushBoxOracle(_KukaOracle):
    """kuka-push-box: push the box to the cross, reacting to its drift and rotation."""

    def target(self, state: np.ndarray) -> np.ndarray:
        ee, box, yaw, goal = _positions(state)
        return pusher_target(ee, box, yaw, goal, self.gains)


#: kuka-park-box phase 1 ends when the box is this close to the slot's row (y); it is then
#: pushed along +x into the slot (phase 2 corrects the remaining yaw on the way).
PARK_ROW_TOLERANCE = 0.012
#: Phase 1 aims this far beyond the row.
PARK_AIM_BEYOND = 0.3
#: Once the box has left phase 1's column by ``PARK_PHASE2_X`` along +x, phase 2 goes on as
#: long as the box stays within ``PARK_PHASE2_DY`` of the row (the slot's side clearance);
#: beyond it, the box would hit a wall: back to phase 1 to straighten it out.
PARK_PHASE2_X = 0.03
PARK_PHASE2_DY = 0.02


#: Where park-box phase 1 pushes the box: the start column, on the slot's row.
PARK_ROW_START = np.array([TASK_CONFIGS["kuka-park-box"].box_center[0], PARK_SLOT_Y])


def _row_aim(box: np.ndarray) -> np.ndarray:
    """Park-box phase 1's aim: along y onto the slot's row, at a point well past it, so that
    the push stays nearly straight while it pulls x back to the phase-1 column."""
    return PARK_ROW_START + np.array([0.0, math.copysign(PARK_AIM_BEYOND, PARK_SLOT_Y - box[1])])


class ParkBoxOracle(_KukaOracle):
    """kuka-park-box: push away from the robot until the box faces the slot, then into it.

    The phase follows from the state: the box is in phase 2 once it lies on the slot's row
    (within ``PARK_ROW_TOLERANCE``), or has already moved along +x and is still close enough
    to the row to fit; otherwise the pusher (re)aligns it in phase 1.
    """

    row_start = PARK_ROW_START

    def phase(self, state: np.ndarray) -> int:
        """1 (push towards the slot's row) or 2 (push into the slot)."""
        box_x, box_y = state[_S["box_x"]], state[_S["box_y"]]
        dy = box_y - PARK_SLOT_Y
        if abs(dy) <= PARK_ROW_TOLERANCE:
            return 2
        if dy > 0.0:
            # Above the row the pusher cannot get behind the box (out of the arm's reach):
            # phase 1 could not help, so try the slot from here.
            return 2
        return 2 if box_x >= self.row_start[0] + PARK_PHASE2_X and -dy <= PARK_PHASE2_DY else 1

    def target(self, state: np.ndarray) -> np.ndarray:
        ee, box, yaw, goal = _positions(state)
        if self.phase(state) == 1:
            remaining = abs(PARK_SLOT_Y - box[1])
            return pusher_target(ee, box, yaw, _row_aim(box), self.gains, remaining=remaining)
        return pusher_target(ee, box, yaw, goal, self.gains)


@dataclass
class SmoothGains:
    """Tuning of :func:`smooth_pusher_velocity` (lengths in metres, speeds in m/s)."""

    push_speed: float = 0.12
    move_speed: float = 0.2
    #: Contact offset per radian of yaw error, and its largest value (as :class:`PusherGains`).
    yaw_gain: float = 0.06
    max_offset: float = 0.02
    #: The pusher goes round the box on a circle this far from its centre: it clears the
    #: corners of an unturned box by 12 mm.
    clearance: float = BOX_HALF * math.sqrt(2.0) + PUSHER_RADIUS + 0.012
    #: Pull onto that circle per metre off it [1/s], and its limit.
    radial_gain: float = 2.0
    max_radial: float = 0.1
    #: Within ``behind_deg[0]`` of the push line (seen from the box) the pusher lines up and
    #: pushes; beyond ``behind_deg[1]`` it goes round; in between the two blend.
    behind_deg: tuple[float, float] = (25.0, 45.0)
    #: Sideways error at which the push starts to fade, and where it has stopped.
    align: tuple[float, float] = (0.003, 0.012)
    #: A pusher that is not lined up holds this far behind contact, pulled there per metre [1/s].
    stage_gap: float = 0.02
    stage_gain: float = 3.0
    #: Sideways correction per metre of error [1/s], limited to ``max_slide`` while pushing (a
    #: fast slide across the face drags the box) and to ``max_slide_free`` when held back.
    lateral_gain: float = 3.0
    max_slide: float = 0.06
    max_slide_free: float = 0.2
    #: The push stops (at once, not fading) when the box is this close to where it goes.
    stop_radius: float = 0.004


def _smoothstep(x: float, low: float, high: float) -> float:
    t = min(max((x - low) / (high - low), 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


def smooth_pusher_velocity(
    ee: np.ndarray,
    box: np.ndarray,
    yaw: float,
    goal: np.ndarray,
    gains: SmoothGains,
    *,
    remaining: float | None = None,
) -> np.ndarray:
    """The pusher's velocity (x, y) [m/s] to push ``box`` towards ``goal``, continuous in the state.

    In the frame of the push (``u`` from the box to ``goal``), with ``psi`` the angle of the
    pusher round the box measured from straight behind it: near ``psi = 0`` the pusher lines
    up sideways on the contact point and pushes at ``push_speed`` (the push fading, and the
    pusher holding a little behind contact, while it is off that point); further round it
    moves along the circle of radius ``clearance`` the short way towards ``psi = 0``. The two
    fields blend over ``behind_deg``, so that no state sits on a switch between them.

    Args:
        ee, box, yaw, goal: as for :func:`pusher_target`.
        gains: the tuning.
        remaining: how far the box still has to go, when that is not its distance to ``goal``.
    """
    to_goal = goal - box
    norm = float(np.hypot(*to_goal))
    dist = norm if remaining is None else remaining
    u = to_goal / norm
    n = np.array([-u[1], u[0]])
    rel = ee - box
    s, lat = float(rel @ u), float(rel @ n)
    yaw_err = float(wrap_quarter_turn(yaw - math.atan2(u[1], u[0])))
    offset = float(np.clip(gains.yaw_gain * yaw_err, -gains.max_offset, gains.max_offset))
    r = math.hypot(s, lat)
    psi = math.atan2(lat, -s)
    # Round the box: along the circle (unit vectors of the polar frame, in (s, lat)).
    e_r = np.array([-math.cos(psi), math.sin(psi)])
    e_psi = np.array([math.sin(psi), math.cos(psi)])
    radial = float(
        np.clip(gains.radial_gain * (gains.clearance - r), -gains.max_radial, gains.max_radial)
    )
    around = -math.copysign(gains.move_speed, psi) * e_psi + radial * e_r
    # Behind it: line up on the contact point and push, or hold back until lined up.
    error = offset - lat
    aligned = 1.0 - _smoothstep(abs(error), *gains.align)
    speed = gains.push_speed if dist > gains.stop_radius else 0.0
    stage = -(CONTACT_DISTANCE + gains.stage_gap)
    hold = float(np.clip(gains.stage_gain * (stage - s), -gains.move_speed, gains.move_speed))
    slide_limit = gains.max_slide + (gains.max_slide_free - gains.max_slide) * (1.0 - aligned)
    slide = float(np.clip(gains.lateral_gain * error, -slide_limit, slide_limit))
    behind = np.array([aligned * speed + (1.0 - aligned) * hold, slide])
    g = _smoothstep(abs(psi), *(math.radians(d) for d in gains.behind_deg))
    v = (1.0 - g) * behind + g * around
    return v[0] * u + v[1] * n


class _SmoothOracle(_KukaOracle):
    gains_class = SmoothGains

    def velocity(self, state: np.ndarray) -> np.ndarray:
        """The strategy's pusher velocity (x, y) [m/s] in one state."""
        raise NotImplementedError

    def target(self, state: np.ndarray) -> np.ndarray:
        ee = _positions(state)[0]
        # One control step at that velocity, at most action_scale per axis (an action of 1).
        step = np.clip(self.velocity(state) * CONTROL_DT, -self.action_scale, self.action_scale)
        return ee + step


class SmoothPushBoxOracle(_SmoothOracle):
    """kuka-push-box, ``strategy="smooth"``: the push of :func:`smooth_pusher_velocity`."""

    def velocity(self, state: np.ndarray) -> np.ndarray:
        ee, box, yaw, goal = _positions(state)
        return smooth_pusher_velocity(ee, box, yaw, goal, self.gains)


#: The smooth park-box strategy: phase 1 pushes at full speed until the box is this close to
#: the slot's row (it overshoots a little instead of creeping up to it) ...
SMOOTH_ROW_TOLERANCE = 0.008
#: ... and, once the pusher has left the box's robot side (more than 30 deg off straight
#: below it), phase 2 holds while the box is within this of the row: a pusher on its way
#: round never sees the phase flip back under it.
SMOOTH_HOLD_DY = 0.03
SMOOTH_BELOW_DEG = 30.0
#: Phase 2 aims at the middle of the success region's x range and stops 2 cm short of it.
SMOOTH_PARK_AIM = np.array([0.25, PARK_SLOT_Y])
SMOOTH_PARK_STOP = 0.02


class SmoothParkBoxOracle(_SmoothOracle):
    """kuka-park-box, ``strategy="smooth"``: up to the slot's row, round the box, into the slot.

    The phase is a function of the state, as for :class:`ParkBoxOracle`, with a margin both
    ways: phase 1 ends only once the box has been pushed to within ``SMOOTH_ROW_TOLERANCE`` of
    the row, and phase 2 goes on while the pusher is on its way round (off the box's robot
    side) and the box within ``SMOOTH_HOLD_DY`` of the row.
    """

    def phase(self, state: np.ndarray) -> int:
        """1 (push towards the slot's row) or 2 (go round and push into the slot)."""
        dy = state[_S["box_y"]] - PARK_SLOT_Y
        if dy >= -SMOOTH_ROW_TOLERANCE:
            return 2
        rel_x = state[_S["ee_x"]] - state[_S["box_x"]]
        rel_y = state[_S["ee_y"]] - state[_S["box_y"]]
        below = math.degrees(math.atan2(abs(rel_x), -rel_y)) < SMOOTH_BELOW_DEG
        return 2 if dy >= -SMOOTH_HOLD_DY and not below else 1

    def velocity(self, state: np.ndarray) -> np.ndarray:
        ee, box, yaw, _ = _positions(state)
        if self.phase(state) == 1:
            # As ParkBoxOracle's phase 1, without slowing down: the push ends at the phase change.
            aim = _row_aim(box)
            return smooth_pusher_velocity(ee, box, yaw, aim, self.gains, remaining=math.inf)
        gains = dataclasses.replace(self.gains, stop_radius=SMOOTH_PARK_STOP)
        return smooth_pusher_velocity(ee, box, yaw, SMOOTH_PARK_AIM, gains)


ORACLES: dict[str, type[_KukaOracle]] = {
    "kuka-push-box": PushBoxOracle,
    "kuka-park-box": ParkBoxOracle,
}
#: ``strategy=`` of :func:`~torchrl_coach.envs.kuka.make_kuka_oracle`: the scripted
#: controllers, task by task.
STRATEGIES: dict[str, dict[str, type[_KukaOracle]]] = {
    "reactive": ORACLES,
    "smooth": {"kuka-push-box": SmoothPushBoxOracle, "kuka-park-box": SmoothParkBoxOracle},
}

__all__ = [
    "ORACLES",
    "STRATEGIES",
    "ParkBoxOracle",
    "PushBoxOracle",
    "PusherGains",
    "SmoothGains",
    "SmoothParkBoxOracle",
    "SmoothPushBoxOracle",
    "pusher_target",
    "smooth_pusher_velocity",
]
