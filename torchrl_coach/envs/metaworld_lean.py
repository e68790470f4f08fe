"""Meta-World's env less the work whose result it discards, the same states bit for bit.

:class:`~torchrl_coach.envs.metaworld.MetaWorldEnv` calls :func:`make_lean` on the Meta-World
env it wraps. Each change replaces one method on that env instance (never the class), keeps
what the method computes and drops only work whose result is thrown away or fixed in
advance; ``tests/test_metaworld.py`` compares every state, the simulator's data, the model's
edits and the env's generator with Meta-World's own env on every task, and
``benchmarks/bench_metaworld_env.py`` times each change against Meta-World's method.
Written by hand because Meta-World (3.1) has no options for any of it.
"""

from __future__ import annotations

import inspect

import numpy as np


def make_lean(env, task: str) -> None:
    """Installs the changes of this module on the Meta-World env ``env`` of ``task``."""
    LeanReset.install(env)
    install_observation_assembly(env)
    if task == "plate-slide":
        install_puck_quaternion(env)


def _no_hand_reset(steps: int = 50) -> None:
    pass


class LeanReset:
    """Meta-World's ``reset()`` without the simulation whose result it throws away.

    ``SawyerXYZEnv.reset`` (Meta-World 3) calls the task's ``reset_model()`` on the state
    the episode ended in, then ``MujocoEnv.reset``, which restores the simulator's initial
    data (``mj_resetData``) and calls ``reset_model()`` again. Each call starts with
    ``_reset_hand``: 50 steps of 5 physics substeps each, about half of what a reset costs
    (``benchmarks/bench_metaworld_env.py``). ``mj_resetData`` overwrites all the simulator
    data that the first call's hand reset wrote. What the first call leaves behind are its
    draw from the env's generator and its edits of the model (object and goal positions),
    and those do not read the hand. So the first call runs here without its hand reset: the
    same draws, the same model edits, the same state after the reset, bit for bit
    (``tests/test_metaworld.py`` compares with Meta-World's own ``reset`` on every task).

    Written by hand because Meta-World has no option for it; :meth:`install` keeps the
    env's own methods and calls them, so only the skipped hand reset differs.
    """

    def __init__(self, env) -> None:
        self.env = env
        self.reset = env.reset  # the class' methods, bound to this env
        self.reset_model = env.reset_model
        self._discarded_call = False

    @classmethod
    def install(cls, env) -> LeanReset:
        """Makes ``env.reset()`` the lean one (instance attributes over the class' methods)."""
        lean = cls(env)
        env.reset = lean.lean_reset
        env.reset_model = lean.lean_reset_model
        return lean

    def lean_reset(self, *args, **kwargs):
        self._discarded_call = True  # the first reset_model() of this reset
        try:
            return self.reset(*args, **kwargs)
        finally:
            self._discarded_call = False

    def lean_reset_model(self):
        if not self._discarded_call:  # after mj_resetData, or called on its own: in full
            return self.reset_model()
        self._discarded_call = False
        self.env._reset_hand = _no_hand_reset
        try:
            return self.reset_model()
        finally:
            del self.env._reset_hand  # the class' method again


def _proper_rotation(matrix: np.ndarray) -> bool:
    """Whether ``matrix`` passes ``Rotation.from_matrix``'s tests by a wide margin.

    scipy takes a matrix as it is where its determinant is positive and each entry of
    ``M M^T`` is within 1e-12 (plus 1e-5 relative) of the identity's; here within 1e-13, so
    that the rounding of these sums (about 1e-16) cannot make the two tests disagree. Python
    floats: numpy's call overhead on 3 x 3 arrays is several times this arithmetic.
    """
    r0, r1, r2 = matrix.tolist()

    def dot(u, v) -> float:
        return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]

    gram_error = max(
        abs(dot(r0, r0) - 1.0),
        abs(dot(r1, r1) - 1.0),
        abs(dot(r2, r2) - 1.0),
        abs(dot(r0, r1)),
        abs(dot(r0, r2)),
        abs(dot(r1, r2)),
    )
    if not gram_error <= 1e-13:  # also False for NaN
        return False
    cross = (
        r1[1] * r2[2] - r1[2] * r2[1],
        r1[2] * r2[0] - r1[0] * r2[2],
        r1[0] * r2[1] - r1[1] * r2[0],
    )
    return dot(r0, cross) > 0.5  # the determinant: +-1 for an orthogonal matrix


def install_puck_quaternion(env) -> None:
    """plate-slide's puck quaternion without scipy's validity checks where they must pass.

    Meta-World's plate-slide turns the puck's rotation matrix (MuJoCo's ``geom_xmat``) into
    the state's quaternion with ``Rotation.from_matrix``, whose checks (a positive
    determinant, an orthogonal matrix, made in scipy's array-API layer) cost about 110 us of
    the task's 530 us step here (``benchmarks/bench_metaworld_env.py``, the step with and
    without them). A matrix that passes the
    stricter :func:`_proper_rotation` is one ``from_matrix`` takes as it is, so
    ``from_matrix(assume_valid=True)`` makes the same conversion, bit for bit
    (``tests/test_metaworld.py``); any other goes to the checked call, which repairs or
    refuses it as scipy does. A scipy whose ``from_matrix`` has no ``assume_valid`` (1.13 has
    none) keeps Meta-World's method.
    """
    from scipy.spatial.transform import Rotation

    if "assume_valid" not in inspect.signature(Rotation.from_matrix).parameters:
        return

    def quaternion() -> np.ndarray:
        matrix = env.data.geom("puck").xmat.reshape(3, 3)
        return Rotation.from_matrix(matrix, assume_valid=_proper_rotation(matrix)).as_quat()

    env._get_quat_objects = quaternion


def install_observation_assembly(env) -> None:
    """``_get_curr_obs_combined_no_goal`` with its 18 values written into one array.

    Meta-World builds the hand, gripper and object part of every observation from
    ``np.split`` views of the objects' positions and quaternions and three nested
    ``np.hstack`` calls, about 50 us of the 310-340 us step of drawer-open and
    button-press-topdown (``benchmarks/bench_metaworld_env.py``). The values are copies of the
    same numbers (the hand's position, the gripper opening computed as Meta-World computes
    it, the objects' positions and quaternions, zero padding), so writing them into their
    slots of one zeroed array gives the same array bit for bit.
    """
    slots = env._obs_obj_max_len

    def observation_no_goal() -> np.ndarray:
        pos_hand = env.get_endeff_pos()
        right, left = env.data.body("rightclaw"), env.data.body("leftclaw")
        gripper = np.clip(np.linalg.norm(right.xpos - left.xpos) / 0.1, 0.0, 1.0)
        positions, quaternions = env._get_pos_objects(), env._get_quat_objects()
        if len(positions) % 3 or len(quaternions) != 4 * (len(positions) // 3):
            raise ValueError(  # Meta-World's asserts and slot assignment fail on these too
                f"{len(positions)} position and {len(quaternions)} quaternion values do not "
                "make whole objects"
            )
        out = np.zeros(4 + slots)
        out[:3] = pos_hand
        out[3] = gripper
        for i in range(len(positions) // 3):
            out[4 + 7 * i : 7 + 7 * i] = positions[3 * i : 3 * i + 3]
            out[7 + 7 * i : 11 + 7 * i] = quaternions[4 * i : 4 * i + 4]
        return out

    env._get_curr_obs_combined_no_goal = observation_no_goal
