"""Teachers that make mistakes: noise models composable with any teacher.

The thesis' simulated teacher is perfect. A person is not: corrections point the wrong way, are
late or are not given at all. These noise models make any :class:`~torchrl_coach.teachers.Teacher`
err in the same ways, each with its own seeded random stream, so that the methods can be
compared as the teacher gets worse (``configs/experiment/robustness.yaml``).

Two levels, applied in this order at every step ``t`` the teacher judges:

1. **The oracle's action** (:class:`NoisyOracle`, wrapping the teacher's ``oracle``): with
   ``a_t`` the agent's action and ``a*`` the oracle's,

   * ``action_std = sigma``: Gaussian noise, ``a* <- a* + N(0, sigma^2)`` per dimension (the
     only model for a teacher that gives actions without judging one: DAgger's expert);
   * ``direction_deg = theta``: the difference ``d = a* - a_t`` rotated by exactly ``theta``
     in the plane spanned by ``d`` and a uniformly random direction orthogonal to it:
     ``d <- cos(theta) d + sin(theta) |d| u``, ``u`` the unit vector along ``z - (z . d) d / |d|^2``
     for ``z ~ N(0, I)``. For 4-D Meta-World actions ``u`` is uniform on the 2-sphere of unit
     vectors orthogonal to ``d`` (gripper included); for 2-D actions (KUKA) it is one of the
     two perpendiculars, each with probability 1/2. ``|d|`` is kept, so the threshold
     ``epsilon`` still sees an error of the same size (CLIC's teacher rotates its
     difference the same way);
   * ``sign_flip = p``: each dimension of ``d`` negated with probability ``p``;

   and the teacher sees ``a_t + d`` as the oracle's action. A feedback teacher's
   ``h = sign(a* - a_t)`` then carries the flipped or rotated sign; an action-giving teacher
   (HG-DAgger's) gives ``a_t + d`` with the wrong direction.
2. **The feedback** (:class:`NoisyTeacher`, wrapping the teacher):

   * ``missed = p``: the whole step's feedback dropped (``h_t = 0``) with probability ``p``;
   * ``delay_steps = d``: the feedback the teacher formed for step ``t - d`` is given at step
     ``t`` (and stored with ``(s_t, a_t)``): a person reacting ``d`` steps late. Feedback
     still pending when an episode ends is discarded, so an episode's first ``d`` steps get
     none.

A step's correction is counted **wrong** on a dimension where ``h_t != 0`` and its sign differs
from the sign of the noiseless ``a* - a_t`` of the step it is stored with (the teacher's own
oracle, before any noise). :meth:`NoisyTeacher.noise_metrics` reports these counts, the dropped
corrections and the sign flips; the recipes log them as ``eval/teacher_*``.

All levels 0 (the default) builds no wrapper at all: the teacher is the one it was.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_coach import settings
from torchrl_coach.teachers.simulated import Oracle, Teacher

#: Each noise model's stream is seeded ``seed + NOISE_SEED_OFFSET * k`` (k = 1, 2, ...), apart
#: from the teacher's own stream (``seed``) and from each other.
NOISE_SEED_OFFSET = 3_000_017


@dataclass(frozen=True)
class TeacherNoise:
    """``teacher.noise.*``: one level per noise model, 0 meaning off."""

    sign_flip: float = 0.0  # p per dimension
    direction_deg: float = 0.0  # theta, degrees
    missed: float = 0.0  # p per step
    delay_steps: int = 0  # d
    action_std: float = 0.0  # sigma

    @property
    def on_oracle(self) -> bool:
        return bool(self.sign_flip or self.direction_deg or self.action_std)

    @property
    def on_feedback(self) -> bool:
        return bool(self.missed or self.delay_steps)

    @property
    def active(self) -> bool:
        return self.on_oracle or self.on_feedback


#: The check of each setting (``torchrl_coach.settings``), by key.
_CHECKS = {
    "sign_flip": settings.probability,
    "direction_deg": settings.direction_error,
    "missed": settings.probability,
    "delay_steps": settings.reaction_delay,
    "action_std": settings.action_noise_std,
}
NOISE_KEYS = tuple(f.name for f in fields(TeacherNoise))


def teacher_noise(node: Any, name: str = "teacher.noise") -> TeacherNoise:
    """The checked noise settings of a config node (``None`` or missing keys: off).

    Raises ``ValueError`` naming the first bad key and what it allows.
    """
    if node is None:
        return TeacherNoise()
    if isinstance(node, DictConfig):
        node = OmegaConf.to_container(node, resolve=True)
    if isinstance(node, TeacherNoise):
        return node
    if not isinstance(node, Mapping):
        raise ValueError(f"{name}={node!r}: a mapping of noise levels, keys {list(NOISE_KEYS)}.")
    unknown = sorted(set(map(str, node)) - set(NOISE_KEYS))
    if unknown:
        raise ValueError(
            f"{name}.{unknown[0]}: no such noise model; choose among {list(NOISE_KEYS)}."
        )
    values = {k: _CHECKS[k](v, f"{name}.{k}") for k, v in node.items() if v is not None}
    return TeacherNoise(**values)


def noise_problems(cfg: DictConfig) -> list[str]:
    """What is wrong with ``teacher.noise`` of a config, one line per setting (empty: fine)."""
    node = (cfg.get("teacher") or {}).get("noise")
    if node is None:
        return []
    if not isinstance(node, Mapping | DictConfig):
        return [f"teacher.noise={node!r}: a mapping of noise levels, keys {list(NOISE_KEYS)}."]
    problems = []
    for key in node:
        try:
            teacher_noise({key: node[key]})
        except ValueError as err:
            problems.append(str(err))
    if problems:
        return problems
    noise = teacher_noise(node)
    method = str(cfg.method.name)
    if method == "dagger" and (noise.on_feedback or noise.sign_flip or noise.direction_deg):
        problems.append(
            "method=dagger: the expert labels states without judging an action, so only "
            "teacher.noise.action_std applies; set sign_flip, direction_deg, missed and "
            "delay_steps to 0."
        )
    if noise.direction_deg and cfg.env.name and _action_dim(cfg) == 1:
        problems.append("teacher.noise.direction_deg: a 1-D action has no direction to rotate.")
    return problems


def _action_dim(cfg: DictConfig) -> int | None:
    from torchrl_coach.envs import ACTION_DIMS, task_family

    try:
        return ACTION_DIMS.get(task_family(cfg.env.name))
    except ValueError:
        return None


class RandomStreams:
    """One ``torch.Generator`` per batch element (or one shared by all), as the teachers use.

    A batched teacher draws element ``r``'s numbers from stream ``r``, so that a run of a
    many-seed job sees the same noise as when run alone.
    """

    def __init__(self, seeds: Sequence[int | None], offset: int) -> None:
        self.generators = []
        for s in seeds:
            g = torch.Generator()
            if s is None:
                g.seed()
            else:
                g.manual_seed(int(s) + offset)
            self.generators.append(g)

    def _draw(self, kind: str, batch_shape: torch.Size, event: Sequence[int]) -> torch.Tensor:
        draw = torch.rand if kind == "uniform" else torch.randn
        n = max(1, batch_shape.numel())
        event = tuple(event)
        if len(self.generators) == 1:
            out = draw((n, *event), generator=self.generators[0], dtype=torch.float64)
        elif len(self.generators) == n:
            out = torch.stack(
                [draw(event, generator=g, dtype=torch.float64) for g in self.generators]
            )
        else:
            raise ValueError(
                f"a noise model has {len(self.generators)} random streams but was asked for "
                f"a batch of {n} steps."
            )
        return out.reshape((*batch_shape, *event))

    def uniform(self, batch_shape: torch.Size, event: Sequence[int] = ()) -> torch.Tensor:
        return self._draw("uniform", batch_shape, event)

    def normal(self, batch_shape: torch.Size, event: Sequence[int] = ()) -> torch.Tensor:
        return self._draw("normal", batch_shape, event)

    def state_dict(self) -> list[torch.Tensor]:
        return [g.get_state() for g in self.generators]

    def load_state_dict(self, state: Sequence[torch.Tensor]) -> None:
        if len(state) != len(self.generators):
            raise ValueError(
                f"noise state holds {len(state)} random streams, this model has "
                f"{len(self.generators)}."
            )
        for g, s in zip(self.generators, state):
            g.set_state(s)


def rotate(difference: torch.Tensor, angle_deg: float, z: torch.Tensor) -> torch.Tensor:
    """``d`` rotated by ``angle_deg`` towards the part of ``z`` orthogonal to it (last dim).

    ``|d|`` is kept and the angle between ``d`` and the result is exactly ``angle_deg``
    (``d = 0`` stays 0). ``z ~ N(0, I)`` makes the direction of rotation uniform.
    """
    theta = math.radians(angle_deg)
    norm = difference.norm(dim=-1, keepdim=True)
    unit = torch.where(norm > 0, difference / norm.clamp_min(1e-300), torch.zeros_like(difference))
    orthogonal = z - (z * unit).sum(-1, keepdim=True) * unit
    orthogonal = orthogonal / orthogonal.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    return math.cos(theta) * difference + math.sin(theta) * norm * orthogonal


class NoisyOracle(Oracle):
    """An oracle whose action carries the action-level noise of :class:`TeacherNoise`.

    Reports ``a_t + d`` (see the module's docstring; with no action in the step, as when
    DAgger's expert labels a state, only ``action_std`` applies and ``a* + noise`` is
    reported). Remembers, for the last step it was asked about, the noiseless difference
    ``a* - a_t`` (:attr:`last_clean_difference`) and the action it reported
    (:attr:`last_action`), which HG-DAgger executes. Without oracle-level noise it reports
    ``a*`` itself.

    Args:
        oracle: the teacher's oracle.
        noise: the levels (only ``action_std``, ``direction_deg`` and ``sign_flip`` are read).
        seeds: one seed per batch element (a single one for an unbatched env).
    """

    def __init__(
        self,
        oracle: Oracle,
        noise: TeacherNoise,
        seeds: Sequence[int | None],
        *,
        action_key: NestedKey = "action",
    ) -> None:
        self.oracle, self.noise, self.action_key = oracle, noise, action_key
        self.streams = {
            name: RandomStreams(seeds, NOISE_SEED_OFFSET * k)
            for k, name in enumerate(("action_std", "direction_deg", "sign_flip"), start=1)
            if getattr(noise, name)
        }
        self.last_clean_difference: torch.Tensor | None = None
        self.last_action: torch.Tensor | None = None
        # dimensions negated by sign_flip, per batch element (as NoisyTeacher.counts)
        self.flipped = torch.zeros(len(seeds), dtype=torch.long)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self.oracle.reset(mask)

    def action(self, tensordict: TensorDictBase) -> torch.Tensor:
        expert = self.oracle.action(tensordict)
        agent = tensordict.get(self.action_key, None)
        batch, event = expert.shape[:-1], expert.shape[-1:]
        noisy = expert
        if "action_std" in self.streams:
            draw = self.streams["action_std"].normal(batch, event).to(expert)
            noisy = expert + self.noise.action_std * draw
        if agent is None:
            if "direction_deg" in self.streams or "sign_flip" in self.streams:
                raise ValueError(
                    "teacher.noise.direction_deg and sign_flip change the difference to the "
                    f"agent's action, which this step does not hold (at {self.action_key!r})."
                )
            self.last_clean_difference = None
            self.last_action = noisy
            return noisy
        agent = agent.to(expert)
        self.last_clean_difference = expert - agent
        if not ("direction_deg" in self.streams or "sign_flip" in self.streams):
            self.last_action = noisy
            return noisy
        # float64: the noisy difference is added back to a_t, and the teacher subtracts a_t
        # again; in float64 the round trip keeps the difference to float32's precision.
        difference = noisy.double() - agent.double()
        if "direction_deg" in self.streams:
            z = self.streams["direction_deg"].normal(batch, event)
            difference = rotate(difference, self.noise.direction_deg, z)
        if "sign_flip" in self.streams:
            flip = self.streams["sign_flip"].uniform(batch, event) < self.noise.sign_flip
            per_step = flip.sum(-1).reshape(-1)
            if per_step.numel() == self.flipped.numel():
                self.flipped += per_step
            else:
                self.flipped[0] += per_step.sum()
            difference = torch.where(flip, -difference, difference)
        self.last_action = (agent.double() + difference).to(expert.dtype)
        return self.last_action

    def state_dict(self) -> dict[str, Any]:
        return {
            "streams": {k: s.state_dict() for k, s in self.streams.items()},
            "flipped": self.flipped.clone(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if set(state["streams"]) != set(self.streams):
            raise ValueError(
                f"teacher noise state holds streams {sorted(state['streams'])}, this teacher "
                f"has {sorted(self.streams)}: the checkpoint was made with other noise settings."
            )
        for k, s in state["streams"].items():
            self.streams[k].load_state_dict(s)
        self.flipped = state["flipped"].clone()


def recording_oracle(teacher: Teacher, seeds: Sequence[int | None]) -> NoisyOracle:
    """The teacher's oracle as a :class:`NoisyOracle`, installed without noise if need be.

    HG-DAgger reads the action the teacher would give from it; the wrong-correction counts
    read the noiseless difference from it.
    """
    inner = teacher.teacher if isinstance(teacher, NoisyTeacher) else teacher
    oracle = getattr(inner, "oracle", None)
    if oracle is None:
        raise ValueError(f"{type(inner).__name__} has no oracle to read the teacher's action from.")
    if not isinstance(oracle, NoisyOracle):
        oracle = NoisyOracle(oracle, TeacherNoise(), seeds, action_key=inner.action_key)
        inner.oracle = oracle
    return oracle


class NoisyTeacher(Teacher):
    """A teacher whose feedback carries the noise of :class:`TeacherNoise`.

    Wraps ``teacher``: installs a :class:`NoisyOracle` as its oracle (where it has one;
    the action-level noise needs it), then drops and delays the feedback it gives. The
    wrapped teacher keeps its own statistics (the feedback it formed); this one's
    ``corrected_steps`` and ``feedback_rate`` count the feedback actually given.

    Args:
        teacher: any teacher (a simulated one, a person-like one).
        noise: the levels (:func:`teacher_noise` reads them from a config).
        seed: the run's seed, or one per batch element (a many-seed job).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_coach.teachers.simulated import Oracle, SimulatedTeacher
        >>> class Zero(Oracle):
        ...     def action(self, td):
        ...         return torch.zeros_like(td["action"])
        >>> perfect = SimulatedTeacher(Zero(), alpha=1.0, tau=0.0, epsilon=0.1, seed=0)
        >>> teacher = NoisyTeacher(perfect, TeacherNoise(sign_flip=1.0), seed=0)
        >>> teacher(TensorDict(action=torch.tensor([0.5, -0.05, -0.3])))
        tensor([ 1.,  0., -1.])
        >>> teacher.noise_metrics()["teacher_wrong_corrections"]
        2
    """

    def __init__(
        self, teacher: Teacher, noise: TeacherNoise, *, seed: int | Sequence[int] | None
    ) -> None:
        super().__init__()
        self.teacher, self.noise = teacher, noise
        seeds = [seed] if seed is None or isinstance(seed, int) else list(seed)
        self.oracle: NoisyOracle | None = None
        if hasattr(teacher, "oracle"):
            teacher.oracle = NoisyOracle(
                teacher.oracle, noise, seeds, action_key=teacher.action_key
            )
            self.oracle = teacher.oracle
        elif noise.on_oracle:
            raise ValueError(
                f"teacher.noise.sign_flip, direction_deg and action_std perturb the oracle's "
                f"action, and {type(teacher).__name__} has no oracle; only missed and "
                "delay_steps apply to it."
            )
        self.missed_streams = RandomStreams(seeds, NOISE_SEED_OFFSET * 4) if noise.missed else None
        self._pending: torch.Tensor | None = None  # delay_steps feedbacks, oldest at _slot
        self._slot = 0
        # per batch element (one per seed of a many-seed job), so each run logs its own
        self.counts = {
            k: torch.zeros(len(seeds), dtype=torch.long)
            for k in ("wrong_corrections", "wrong_correction_steps", "missed")
        }

    # The transform sets the action key on the teacher it is given: pass it on.
    @property
    def action_key(self) -> NestedKey:
        return self.teacher.action_key

    @action_key.setter
    def action_key(self, key: NestedKey) -> None:
        self.teacher.action_key = key
        if self.oracle is not None:
            self.oracle.action_key = key

    def probability(self, step: int | None = None) -> float:
        """The wrapped teacher's ``P_h`` (before ``missed`` drops any feedback)."""
        return self.teacher.probability(step)

    def _feedback(self, tensordict: TensorDictBase) -> torch.Tensor:
        h = self.teacher(tensordict)
        batch = tensordict.batch_size
        if self.missed_streams is not None:
            drop = self.missed_streams.uniform(batch) < self.noise.missed
            self._count("missed", (h != 0).any(-1) & drop)
            h = torch.where(drop.unsqueeze(-1), torch.zeros_like(h), h)
        if self.noise.delay_steps:
            h = self._delayed(h)
        if self.oracle is not None and self.oracle.last_clean_difference is not None:
            clean = torch.sign(self.oracle.last_clean_difference).to(h)
            wrong = (h != 0) & (h != clean)
            self._count("wrong_corrections", wrong.sum(-1))
            self._count("wrong_correction_steps", wrong.any(-1))
        return h

    def _count(self, name: str, per_step: torch.Tensor) -> None:
        counts, per_step = self.counts[name], per_step.reshape(-1).long()
        if per_step.numel() == counts.numel():
            counts += per_step
        else:  # one stream for a whole batch: one count
            counts[0] += per_step.sum()

    def _delayed(self, h: torch.Tensor) -> torch.Tensor:
        # A ring of the last d feedbacks: the oldest is given now, today's takes its place.
        if self._pending is None:
            self._pending = torch.zeros(self.noise.delay_steps, *h.shape, dtype=h.dtype)
        given = self._pending[self._slot].clone()
        self._pending[self._slot] = h
        self._slot = (self._slot + 1) % self.noise.delay_steps
        return given

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self.teacher.reset(mask)
        if self._pending is not None:  # a new episode: late feedback on the last one is void
            if mask is None or self._pending.dim() == 2:
                self._pending.zero_()
            else:
                self._pending[:, mask.reshape(self._pending.shape[1:-1])] = 0

    def noise_metrics(self, element: int | None = None) -> dict[str, float]:
        """Cumulative counts, for the logs (the levels are in the run's config): of batch element
        ``element`` (run ``r`` of a many-seed job), or summed over the batch (``None``)."""

        def pick(counts: torch.Tensor) -> int:
            return int(counts.sum() if element is None else counts[element])

        metrics: dict[str, float] = {f"teacher_{k}": pick(v) for k, v in self.counts.items()}
        if self.oracle is not None:
            metrics["teacher_sign_flips"] = pick(self.oracle.flipped)
        return metrics

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state.update(
            teacher=self.teacher.state_dict(),
            oracle=self.oracle.state_dict() if self.oracle is not None else None,
            missed=self.missed_streams.state_dict() if self.missed_streams is not None else None,
            pending=self._pending,
            slot=self._slot,
            counts={k: v.clone() for k, v in self.counts.items()},
        )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "counts" not in state:
            raise ValueError(
                "the checkpoint's teacher has no noise state: it was made without "
                "teacher.noise, which this run sets."
            )
        super().load_state_dict(state)
        self.teacher.load_state_dict(state["teacher"])
        if self.oracle is not None:
            self.oracle.load_state_dict(state["oracle"])
        if self.missed_streams is not None:
            self.missed_streams.load_state_dict(state["missed"])
        self._pending = state["pending"].clone() if state["pending"] is not None else None
        self._slot = int(state["slot"])
        self.counts = {k: v.clone() for k, v in state["counts"].items()}


def with_noise(
    teacher: Teacher, noise: TeacherNoise | Any, seed: int | Sequence[int] | None
) -> Teacher:
    """``teacher`` as it is where every level is 0, else wrapped in a :class:`NoisyTeacher`."""
    noise = teacher_noise(noise)
    return NoisyTeacher(teacher, noise, seed=seed) if noise.active else teacher


def noisy_oracle(oracle: Oracle, noise: TeacherNoise | Any, seed: int | None) -> Oracle:
    """An action-giving expert (DAgger's) with ``action_std``; ``oracle`` itself without."""
    noise = teacher_noise(noise)
    return NoisyOracle(oracle, noise, [seed]) if noise.action_std else oracle


def noise_metrics(teacher: Any, element: int | None = None) -> dict[str, float]:
    """The teacher's noise statistics (of run ``element`` of a many-seed job), or nothing
    for a teacher without noise."""
    return teacher.noise_metrics(element) if isinstance(teacher, NoisyTeacher) else {}
