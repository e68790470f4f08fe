"""N seeded Meta-World envs stepped as one TorchRL env of batch size ``[N]``.

The many-seeds loop steps one env per seed. TorchRL's ``SerialEnv`` of N
:class:`~torchrl_coach.envs.metaworld.MetaWorldEnv` makes N TorchRL steps per step,
each with its own tensordicts and checks; with the simulator's step at about a
quarter of a millisecond, that bookkeeping took about as long as the physics
(``benchmarks/bench_batch_env.py``). :class:`MetaWorldBatchEnv` steps the same N
envs, with the same seeds and the same arithmetic
(:meth:`~torchrl_coach.envs.metaworld.MetaWorldEnv.raw_step`), and builds one
tensordict of N rows per step, so sub-env ``k`` goes through exactly the states of
``MetaWorldEnv(task, seed=seeds[k])`` (tested against ``SerialEnv``).

An episode that ends resets only its own sub-env: TorchRL's ``step_and_maybe_reset``
passes the ``"_reset"`` mask, and the rows it leaves out keep their state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from torchrl_coach.envs.metaworld import (
    MAX_EPISODE_STEPS,
    OBSERVATION_DIMS,
    MetaWorldEnv,
    canonical_task,
    check_env_options,
    observation_from_state,
)
from torchrl_coach.envs.specs import set_task_specs


class MetaWorldBatchEnv(EnvBase):
    """``len(seeds)`` Meta-World envs of one task, one per seed, as one batched env.

    Keys and specs are those of :class:`~torchrl_coach.envs.metaworld.MetaWorldEnv`
    with a leading dimension of ``len(seeds)``.

    Args:
        task: ``plate-slide``, ``drawer-open`` or ``button-press-topdown``.
        seeds: one seed per sub-env (sub-env ``k`` is ``MetaWorldEnv(task, seed=seeds[k])``).
        observation: ``"relative"`` or ``"absolute"``.
        max_episode_steps: episode time limit (the thesis: 500).

    Examples:
        >>> import torch
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = MetaWorldBatchEnv("plate-slide", seeds=[0, 1, 2])
        >>> check_env_specs(env)
        >>> td = env.rand_step(env.reset())
        >>> td["next", "observation"].shape
        torch.Size([3, 6])
    """

    def __init__(
        self,
        task: str,
        *,
        seeds: Sequence[int],
        observation: str = "relative",
        max_episode_steps: int = MAX_EPISODE_STEPS,
        device: str | torch.device = "cpu",
    ) -> None:
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("MetaWorldBatchEnv needs at least one seed.")
        super().__init__(device=device, batch_size=torch.Size([len(seeds)]))
        self.task = canonical_task(task)
        check_env_options(observation, max_episode_steps)
        self.seeds = seeds
        self.observation_kind = observation
        self.max_episode_steps = max_episode_steps
        n = len(seeds)
        set_task_specs(
            self,
            observation_dim=OBSERVATION_DIMS[observation],
            state_dim=39,
            action_dim=4,
            batch_shape=(n,),
        )
        self._envs: list[MetaWorldEnv] | None = None
        # each sub-env's latest state and success flag: what a partial reset leaves as it is
        self._states = np.zeros((n, 39))
        self._success = np.zeros(n, dtype=bool)

    @property
    def envs(self) -> list[MetaWorldEnv]:
        """The sub-envs, made at first use (as ``SerialEnv`` starts its own): a batch whose
        stepping goes to a worker process is never stepped, nor made, here."""
        if self._envs is None:
            # the single env does the seeding and the per-episode goal draws
            self._envs = [
                MetaWorldEnv(
                    self.task,
                    observation=self.observation_kind,
                    seed=s,
                    max_episode_steps=self.max_episode_steps,
                )
                for s in self.seeds
            ]
        return self._envs

    def _out(self, **done: np.ndarray) -> TensorDictBase:
        out = {
            "observation": torch.as_tensor(
                observation_from_state(self._states, self.observation_kind), dtype=torch.float32
            ),
            "state": torch.tensor(self._states, dtype=torch.float64),
            "success": torch.tensor(self._success[:, None]),
        }
        out.update({k: torch.as_tensor(v) for k, v in done.items()})
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            rows = list(range(len(self.seeds)))
        else:
            rows = reset.reshape(-1).nonzero().view(-1).tolist()
        for k in rows:
            self._states[k] = self.envs[k].raw_reset()
            self._success[k] = False
        false = np.zeros((len(self.seeds), 1), dtype=bool)
        return self._out(done=false, terminated=false.copy(), truncated=false.copy())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        n = len(self.seeds)
        if action.shape != (n, 4):
            raise ValueError(
                f"{self.task}: a batch of {n} envs takes actions of shape ({n}, 4), "
                f"got {tuple(action.shape)}."
            )
        a = action.detach().cpu().numpy()
        finite = np.isfinite(a).all(axis=-1)
        if not finite.all():  # before any sub-env moves, so that none has taken the step
            k = int(np.flatnonzero(~finite)[0])
            raise ValueError(
                f"{self.task}: the action of sub-env {k} is not finite ({a[k]}); the step "
                "was not taken."
            )
        reward = np.empty((n, 1), dtype=np.float32)
        truncated = np.empty((n, 1), dtype=bool)
        for k, env in enumerate(self.envs):
            self._states[k], reward[k, 0], self._success[k], truncated[k, 0] = env.raw_step(a[k])
        success = self._success[:, None]
        return self._out(
            reward=reward,
            terminated=success.copy(),
            truncated=truncated & ~success,
            done=success | truncated,
        )

    def _set_seed(self, seed: int | None) -> None:
        # as SerialEnv seeds its sub-envs: seed, seed + 1, ...
        if seed is not None:
            for k, env in enumerate(self.envs):
                env._set_seed(seed + k)

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            for env in self._envs or []:
                env.close(raise_if_closed=False)
            self._envs = None
        finally:
            super().close(raise_if_closed=raise_if_closed)
