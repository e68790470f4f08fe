"""Meta-World tasks of the thesis as TorchRL environments, with their oracles.

The thesis used Meta-World's ``-v2`` tasks; the installed Meta-World (3.x)
ships them as ``-v3`` (same scenes and scripted policies, ported to the current
MuJoCo bindings). The ``-v2`` names are accepted as aliases of ``-v3``.

Observations follow the thesis' text (section 4.1.1), whose formulas have the
two labels swapped:

* ``relative`` (6 values): ``[object - end effector, goal - object]``
* ``absolute`` (9 values): ``[end effector, object, goal]``

The full 39-value Meta-World observation is kept at ``"state"`` for the
oracle. Episodes end on Meta-World's success flag or after 500 steps, and each
episode draws a new object/goal position from the task's distribution.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from torchrl_coach.envs.metaworld_lean import make_lean
from torchrl_coach.envs.oracle_action import check_oracle_action, shape_oracle_action
from torchrl_coach.envs.specs import set_task_specs
from torchrl_coach.teachers.simulated import Oracle

#: Thesis name -> (Meta-World task, scripted policy class name)
METAWORLD_TASKS: dict[str, tuple[str, str]] = {
    "plate-slide": ("plate-slide-v3", "SawyerPlateSlideV3Policy"),
    "drawer-open": ("drawer-open-v3", "SawyerDrawerOpenV3Policy"),
    "button-press-topdown": ("button-press-topdown-v3", "SawyerButtonPressTopdownV3Policy"),
}
OBSERVATION_DIMS = {"relative": 6, "absolute": 9}
OBSERVATIONS = tuple(OBSERVATION_DIMS)
MAX_EPISODE_STEPS = 500

# Slices of Meta-World's 39-value observation.
_EE, _OBJ, _GOAL = slice(0, 3), slice(4, 7), slice(36, 39)


def check_env_options(observation: str, max_episode_steps: int) -> None:
    """Raises where an observation layout or an episode time limit is not one allowed."""
    if observation not in OBSERVATIONS:
        raise ValueError(
            f"unknown observation {observation!r}; choose one of {list(OBSERVATIONS)}."
        )
    if not 1 <= max_episode_steps <= MAX_EPISODE_STEPS:
        raise ValueError(
            f"max_episode_steps must be in [1, {MAX_EPISODE_STEPS}], got {max_episode_steps}."
        )


def observation_from_state(state: np.ndarray, observation: str) -> np.ndarray:
    """The thesis' observation (relative or absolute) from Meta-World's state."""
    ee, obj, goal = state[..., _EE], state[..., _OBJ], state[..., _GOAL]
    if observation == "relative":
        return np.concatenate([obj - ee, goal - obj], axis=-1)
    return np.concatenate([ee, obj, goal], axis=-1)


class MetaWorldEnv(EnvBase):
    """One Meta-World task as the thesis uses it.

    Written as a dedicated :class:`~torchrl.envs.EnvBase` rather than
    ``GymWrapper`` plus transforms: the observation layout, the success flag
    from ``info`` and the end-on-success rule are all task-specific, and one
    flat ``_step`` keeps the per-step overhead at a fraction of the generic
    wrapper's (this loop runs 75000 times per training, often with 16 seeds).

    Keys: ``"observation"`` (float32, 6 or 9 values), ``"state"`` (the full
    float64 Meta-World observation, for oracles), ``"success"``, ``"reward"``,
    ``"done"``, ``"terminated"`` (success), ``"truncated"`` (500 steps).

    Args:
        task: ``plate-slide``, ``drawer-open`` or ``button-press-topdown``
            (``-v2``/``-v3`` suffixes accepted).
        observation: ``"relative"`` or ``"absolute"``.
        seed: seeds the task's goal/object distribution.
        render_mode: ``"rgb_array"`` to allow :meth:`render`.
        max_episode_steps: episode time limit (the thesis: 500).
    """

    def __init__(
        self,
        task: str,
        *,
        observation: str = "relative",
        seed: int | None = None,
        render_mode: str | None = None,
        camera_name: str | None = None,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        self.task = canonical_task(task)
        check_env_options(observation, max_episode_steps)
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        mw_name = METAWORLD_TASKS[self.task][0]
        cls = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{mw_name}-goal-observable"]
        kwargs = {} if render_mode is None else {"render_mode": render_mode}
        self._env = cls(seed=seed, **kwargs)
        if camera_name is not None:
            self._env.camera_name = camera_name
        # A new goal/object position per episode, drawn from the env's own
        # (seeded) generator rather than numpy's global one.
        self._env._freeze_rand_vec = False
        self._env.seeded_rand_vec = True
        # Meta-World's own code less the work it discards, the same states bit for bit
        make_lean(self._env, self.task)
        self.observation_kind = observation
        self.max_episode_steps = max_episode_steps
        set_task_specs(
            self, observation_dim=OBSERVATION_DIMS[observation], state_dim=39, action_dim=4
        )
        if seed is not None:
            self.set_seed(seed)

    # --- EnvBase API -----------------------------------------------------------------
    def _obs_td(self, state: np.ndarray, success: bool) -> dict[str, torch.Tensor]:
        return {
            "observation": torch.as_tensor(
                observation_from_state(state, self.observation_kind), dtype=torch.float32
            ),
            "state": torch.as_tensor(state, dtype=torch.float64),
            "success": torch.tensor([success]),
        }

    def raw_reset(self) -> np.ndarray:
        """Starts an episode; returns Meta-World's state (what :meth:`_reset` wraps)."""
        state, _ = self._env.reset()
        self._t = 0
        return state

    def raw_step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """One step with a finite ``(4,)`` action: ``(state, reward, success, truncated)``,
        ``truncated`` at the time limit whether or not the step also succeeded.

        The arithmetic of :meth:`_step` without the tensors, for a batch of these envs
        (:class:`~torchrl_coach.envs.metaworld_batch.MetaWorldBatchEnv`) to stack.
        """
        state, reward, _, truncated, info = self._env.step(np.clip(action, -1.0, 1.0))
        self._t += 1
        truncated = bool(truncated) or self._t >= self.max_episode_steps
        return state, reward, bool(info["success"]), truncated

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        state = self.raw_reset()
        out = self._obs_td(state, False)
        false = torch.zeros(1, dtype=torch.bool)
        out.update(done=false, terminated=false.clone(), truncated=false.clone())
        return TensorDict(out, batch_size=[], device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape != (4,):
            raise ValueError(
                f"{self.task}: action must have shape (4,), got {tuple(action.shape)}."
            )
        a = action.detach().cpu().numpy()
        if not np.isfinite(a).all():
            raise ValueError(f"{self.task}: action is not finite ({a}); the step was not taken.")
        state, reward, success, truncated = self.raw_step(a)
        out = self._obs_td(state, success)
        out.update(
            reward=torch.tensor([reward], dtype=torch.float32),
            terminated=torch.tensor([success]),
            truncated=torch.tensor([truncated and not success]),
            done=torch.tensor([success or truncated]),
        )
        return TensorDict(out, batch_size=[], device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._env.seed(int(seed))

    def render(self) -> np.ndarray:
        """An RGB frame of the scene (needs ``render_mode="rgb_array"``)."""
        return self._env.render()

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            self._env.close()
        finally:
            super().close(raise_if_closed=raise_if_closed)


def _ignore_gain_warning() -> None:
    # The scripted policies scale a position error by a gain and warn when the result
    # leaves [-1, 1] ("Constant(s) may be too high"). Harmless: MetaWorldOracle.action clips
    # to the bounds, as the env would, and the teacher compares against that. Filtered (that
    # message, those policies) where an oracle is made or unpickled, not around each call on
    # the hot path; filterwarnings replaces an identical filter, so the list does not grow.
    warnings.filterwarnings(
        "ignore", message=r"Constant\(s\) may be too high", module=r"metaworld\.policies"
    )


class MetaWorldOracle(Oracle):
    """Meta-World's scripted policy for a task, read from ``"state"``.

    Args:
        task: the task (as :class:`MetaWorldEnv` accepts it).
        state_key: where the full Meta-World observation is.
        oracle_action: ``"raw"`` (the scripted policy's command as it is, often far beyond
            ``[-1, 1]``: the thesis' teacher), ``"clipped"`` or ``"normalized"``; see
            :mod:`torchrl_coach.envs.oracle_action`.
    """

    def __init__(self, task: str, state_key: str = "state", oracle_action: str = "raw") -> None:
        import metaworld.policies as policies

        self.task = canonical_task(task)
        self.policy = getattr(policies, METAWORLD_TASKS[self.task][1])()
        _ignore_gain_warning()
        self.state_key = state_key
        self.oracle_action = check_oracle_action(oracle_action)

    def __setstate__(self, state: dict) -> None:  # unpickled in an overlap worker
        self.__dict__.update(state)
        _ignore_gain_warning()

    def action(self, tensordict: TensorDictBase) -> torch.Tensor:
        state = tensordict.get(self.state_key).detach().cpu().numpy()
        if state.ndim == 1:
            actions = self.policy.get_action(state)
        else:
            flat = state.reshape(-1, state.shape[-1])
            actions = np.stack([self.policy.get_action(s) for s in flat])
            actions = actions.reshape(*state.shape[:-1], -1)
        actions = shape_oracle_action(actions, self.oracle_action)
        return torch.from_numpy(actions.astype(np.float32))


def canonical_task(task: str) -> str:
    """``plate-slide``, ``plate_slide``, ``plate-slide-v2``, ``-v3`` -> ``plate-slide``."""
    name = task.replace("_", "-")
    for suffix in ("-v2", "-v3"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    if name not in METAWORLD_TASKS:
        raise ValueError(
            f"unknown Meta-World task {task!r}; choose one of {sorted(METAWORLD_TASKS)} "
            "(with or without a -v2/-v3 suffix)."
        )
    return name
