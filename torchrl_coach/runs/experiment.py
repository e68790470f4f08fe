"""Building, evaluating and saving one D-COACH / BD-COACH run from a config.

The recipes (``recipes/train.py``, ``recipes/teach.py``) read top to bottom;
what they share lives here: checking a config before any work starts, making
the environment, teacher, networks, buffer and updater, evaluating a policy
and saving or restoring a run.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.collectors import BaseCollector, Collector
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_coach import settings
from torchrl_coach.collectors import OverlappedCollector
from torchrl_coach.data.buffer import make_correction_buffer
from torchrl_coach.envs import ACTION_DIMS, make_env, make_oracle, task_family
from torchrl_coach.envs.metaworld import OBSERVATIONS
from torchrl_coach.envs.oracle_action import check_oracle_action
from torchrl_coach.envs.transforms.teacher import TeacherTransform
from torchrl_coach.modules.models import make_human_model, make_policy
from torchrl_coach.modules.stacked import StackedPolicy
from torchrl_coach.objectives.corrective import HUMAN_MODEL_FEEDBACK
from torchrl_coach.runs.checkpoint import (
    checkpoint_bytes,
    load_checkpoint,
    save_checkpoint,
    write_atomically,
)
from torchrl_coach.runs.tracking import logger_problems
from torchrl_coach.teachers.noise import noise_problems, with_noise
from torchrl_coach.teachers.simulated import SimulatedTeacher, Teacher
from torchrl_coach.trainers.dagger import dagger_problems
from torchrl_coach.trainers.hg_dagger import hg_dagger_problems
from torchrl_coach.trainers.updater import METHODS, CoachUpdater, check_method

EVAL_SEED_OFFSET = 1_000_003
LOGGERS = ("csv", "wandb")
# num_seeds > 1: one batched Meta-World env, TorchRL's SerialEnv or ParallelEnv
BATCHED = ("vector", "serial", "parallel")
#: The recipe's methods: the CoachUpdater's, DAgger (Algorithm 1, its own loop) and HG-DAgger.
RECIPE_METHODS = (*METHODS, "dagger", "hg_dagger")


def check_recipe_method(method: str) -> str:
    """``"D-COACH"`` -> ``"d_coach"``, ``"dagger"``; raises on anything else."""
    name = method.lower().replace("-", "_")
    if name not in RECIPE_METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(RECIPE_METHODS)}.")
    return name


def updater_settings(cfg: DictConfig) -> dict[str, Any]:
    """The config's settings of a COACH updater, one run's or many runs' (the same keys)."""
    return {
        "error_magnitude": settings.error_magnitude(cfg.error_magnitude),
        "buffer_sampling_rate": int(cfg.buffer_sampling_rate),
        "policy_lr": float(cfg.policy_lr),
        "human_model_lr": float(cfg.human_model_lr),
        "human_model_feedback": str(cfg.get("human_model_feedback", "continuous")),
    }


def _checked(problems: list[str], check: Any, *args: Any) -> Any:
    """``check(*args)``, or ``None`` with its complaint added to ``problems``."""
    try:
        return check(*args)
    except ValueError as err:
        problems.append(str(err))
        return None


def config_problems(cfg: DictConfig, *, min_eval_interval: int = 1) -> list[str]:
    """What is wrong with a train or teach config, one line per setting (checks in
    :mod:`torchrl_coach.settings`); empty when it can run."""
    problems: list[str] = []
    family = _checked(problems, task_family, cfg.env.name)
    method = _checked(problems, check_recipe_method, cfg.method.name)
    if method == "dagger":
        problems += dagger_problems(cfg)
    if method == "hg_dagger":
        problems += hg_dagger_problems(cfg)
    if method in ("coach", "dagger", "hg_dagger") and cfg.teacher.kind != "simulated":
        problems.append(
            f"method={method} runs with the simulated teacher (recipes/train.py), "
            f"not teacher={cfg.teacher.kind!r}."
        )
    _checked(problems, settings.choice, cfg.observation, "observation", OBSERVATIONS)
    _checked(
        problems,
        settings.error_magnitude,
        cfg.error_magnitude,
        "error_magnitude",
        ACTION_DIMS.get(family),
    )
    batch = _checked(problems, settings.batch_size, cfg.batch_size)
    _checked(problems, settings.buffer_size, cfg.buffer_size, batch or 1)
    _checked(problems, settings.buffer_sampling_rate, cfg.buffer_sampling_rate)
    for name in ("policy_lr", "human_model_lr"):
        _checked(problems, settings.learning_rate, cfg[name], name)
    for name in ("policy_cells", "human_model_cells"):
        _checked(problems, settings.layer_sizes, cfg[name], name)
    _checked(
        problems,
        settings.choice,
        cfg.get("human_model_feedback", "continuous"),
        "human_model_feedback",
        HUMAN_MODEL_FEEDBACK,
    )
    _checked(problems, settings.seed, cfg.seed)
    for name in ("total_steps", "eval_episodes", "num_threads", "num_seeds", "update_threads"):
        _checked(problems, settings.integer, cfg.get(name, 1), name, 1)
    # (a teaching session counts episodes between evaluations, 0 meaning none)
    _checked(problems, settings.integer, cfg.eval_interval, "eval_interval", min_eval_interval)
    if "max_episode_steps" in cfg.env:
        _checked(problems, settings.integer, cfg.env.max_episode_steps, "env.max_episode_steps")
    for name in ("overlap", "eval_worker"):
        _checked(problems, settings.boolean_or_auto, cfg.get(name, False), name)
    here = _checked(problems, settings.integer, cfg.get("envs_in_process", 0), "envs_in_process", 0)
    seeds = cfg.get("num_seeds", 1)
    if isinstance(here, int) and here and isinstance(seeds, int) and here >= seeds > 1:
        problems.append(
            f"envs_in_process={here}: must be < num_seeds={seeds} (the env worker steps "
            "at least one of the envs)."
        )
    for name in ("progress", "checkpoint", "realtime"):
        if name in cfg:
            _checked(problems, settings.boolean, cfg[name], name)
    _checked(problems, settings.choice, cfg.get("batched_env", "vector"), "batched_env", BATCHED)
    _checked(problems, settings.choice, cfg.get("collector", "lean"), "collector", COLLECTORS)
    teacher = cfg.teacher
    if teacher.kind == "simulated":
        _checked(problems, settings.alpha, teacher.alpha, "teacher.alpha")
        _checked(problems, settings.tau, teacher.tau, "teacher.tau")
        _checked(problems, settings.epsilon, teacher.epsilon, "teacher.epsilon")
        _checked(problems, check_oracle_action, teacher.get("oracle_action", "raw"))
    elif teacher.kind == "person":
        from torchrl_coach.envs.kuka.person_teacher import person_teacher_problems

        problems += person_teacher_problems(cfg)
    problems += noise_problems(cfg)
    strategy = cfg.env.get("strategy")
    if strategy is not None and family == "kuka":
        from torchrl_coach.envs.kuka.oracles import STRATEGIES

        _checked(problems, settings.choice, strategy, "env.strategy", sorted(STRATEGIES))
    elif strategy is not None and family is not None:
        problems.append(
            f"env.strategy={strategy!r}: a Meta-World task has one scripted policy; "
            "strategies are for the KUKA tasks (env=kuka_push_box, env=kuka_park_box)."
        )
    if cfg.get("overlap", False) is True and cfg.get("batched_env", "vector") == "parallel":
        problems.append(
            "overlap=true steps the envs in one second process; batched_env=parallel steps "
            "each in a process of its own (choose one)."
        )
    _checked(problems, settings.choice, cfg.logger.backend, "logger", LOGGERS)
    problems += logger_problems(cfg)
    if cfg.resume is not None and not (Path(str(cfg.resume)) / CHECKPOINT_NAME).is_file():
        problems.append(f"resume={cfg.resume}: no {CHECKPOINT_NAME} in that folder.")
    return problems


def validate_config(cfg: DictConfig) -> None:
    """Raises ``ValueError`` naming the bad values and what is allowed, before any work."""
    problems = config_problems(cfg)
    if problems:
        raise ValueError("invalid configuration:\n  - " + "\n  - ".join(problems))


def env_kwargs(cfg: DictConfig) -> dict[str, Any]:
    extra = cfg.env.get("env_kwargs", None)
    kwargs = dict(OmegaConf.to_container(extra, resolve=True)) if extra else {}
    if "max_episode_steps" in cfg.env:
        kwargs["max_episode_steps"] = int(cfg.env.max_episode_steps)
    if task_family(cfg.env.name) == "metaworld":
        kwargs["observation"] = cfg.observation
    return kwargs


def make_base_env(cfg: DictConfig, seed: int, **extra: Any) -> EnvBase:
    return base_env_factory(cfg, seed, **extra)()


def base_env_factory(cfg: DictConfig, seed: int, **extra: Any) -> partial:
    """A picklable maker of the run's env (plain values only, no config object)."""
    return partial(make_env, str(cfg.env.name), seed=seed, **env_kwargs(cfg), **extra)


def make_simulated_teacher(cfg: DictConfig, seed: int | list[int]) -> Teacher:
    """The training run's teacher: ``teacher=simulated`` (the thesis') or ``teacher=person``."""
    if cfg.teacher.kind == "person":
        from torchrl_coach.envs.kuka.person_teacher import make_person_teacher

        return with_noise(make_person_teacher(cfg, seed), cfg.teacher.get("noise"), seed)
    if cfg.teacher.kind != "simulated":
        raise ValueError(
            f"teacher={cfg.teacher.kind!r}: a training run's teacher is simulated; choose "
            "one of ['simulated', 'person'] (a person teaches with recipes/teach.py)."
        )
    oracle_action = str(cfg.teacher.get("oracle_action", "raw"))
    logging.getLogger(__name__).info(
        "simulated teacher: teacher.oracle_action=%s, alpha=%s, tau=%s, epsilon=%s",
        *(oracle_action, cfg.teacher.alpha, cfg.teacher.tau, cfg.teacher.epsilon),
    )
    teacher = SimulatedTeacher(
        make_oracle(cfg.env.name, strategy=cfg.env.get("strategy"), oracle_action=oracle_action),
        alpha=float(cfg.teacher.alpha),
        tau=float(cfg.teacher.tau),
        epsilon=float(cfg.teacher.epsilon),
        seed=seed,
    )
    return with_noise(teacher, cfg.teacher.get("noise"), seed)  # itself when noise is off


@dataclass
class Run:
    """Everything one training run is made of."""

    env: TransformedEnv
    eval_env: EnvBase
    teacher: Teacher
    policy: TensorDictModule
    human_model: TensorDictModule | None
    buffer: TensorDictReplayBuffer | None  # None for COACH (Algorithm 2 keeps no buffer)
    updater: CoachUpdater
    meta: dict[str, Any]
    #: makes another copy of ``env``'s base env (same task, seed, options); picklable
    env_factory: partial | None = None
    #: what acts in ``env`` during training, where it is not ``policy`` (HG-DAgger's teacher
    #: takes over); ``policy`` alone is evaluated and saved
    acting_policy: TensorDictModuleBase | None = None
    #: makes another copy of ``eval_env`` (an evaluation worker's); picklable
    eval_env_factory: partial | None = None


def _kuka(cfg: DictConfig) -> str:
    # a policy trained on observations in metres must not resume on scaled ones, or back
    return "kuka-normalized" if env_kwargs(cfg).get("observation_norm", False) else "kuka"


def run_meta(cfg: DictConfig, observation_dim: int, action_dim: int) -> dict[str, Any]:
    """What a checkpoint must match to be loaded into this run."""
    return {
        "task": cfg.env.name.replace("_", "-"),
        "method": check_recipe_method(cfg.method.name),
        "observation": cfg.observation if task_family(cfg.env.name) == "metaworld" else _kuka(cfg),
        "observation_dim": observation_dim,
        "action_dim": action_dim,
        "policy_cells": list(cfg.policy_cells),
        "human_model_cells": list(cfg.human_model_cells),
    }


def build_run(
    cfg: DictConfig, *, teacher: Teacher | None = None, scratch_dir: str | Path | None = None
) -> Run:
    """Makes the env (with its teacher), the networks, the buffer and the updater."""
    validate_config(cfg)
    if cfg.method.name == "hg_dagger":
        from torchrl_coach.runs.hg_dagger_training import build_hg_dagger_run

        return build_hg_dagger_run(cfg, teacher=teacher)
    torch.manual_seed(int(cfg.seed))
    if teacher is None:
        teacher = make_simulated_teacher(cfg, int(cfg.seed))
    env_factory = base_env_factory(cfg, int(cfg.seed))
    base_env = env_factory()
    env = TransformedEnv(base_env, TeacherTransform(teacher))
    eval_env_factory = base_env_factory(cfg, int(cfg.seed) + EVAL_SEED_OFFSET)
    eval_env = eval_env_factory()
    observation_dim = env.observation_spec["observation"].shape[-1]
    action_dim = env.action_spec.shape[-1]
    policy = make_policy(observation_dim, action_dim, num_cells=cfg.policy_cells)
    method = check_method(cfg.method.name)
    human_model = None
    if method == "bd_coach":
        human_model = make_human_model(observation_dim, action_dim, num_cells=cfg.human_model_cells)
    buffer = None
    if method != "coach":
        buffer = make_correction_buffer(
            int(cfg.buffer_size), batch_size=int(cfg.batch_size), scratch_dir=scratch_dir
        )
    updater = CoachUpdater(
        method,
        policy=policy,
        human_model=human_model,
        buffer=buffer,
        action_spec=env.action_spec,
        **updater_settings(cfg),
    )
    return Run(
        env=env,
        eval_env=eval_env,
        eval_env_factory=eval_env_factory,
        teacher=teacher,
        policy=policy,
        human_model=human_model,
        buffer=buffer,
        updater=updater,
        meta=run_meta(cfg, observation_dim, action_dim),
        env_factory=env_factory,
    )


#: ``collector=`` of the recipe: how a single run's steps are driven (see TrainingSteps)
COLLECTORS = ("lean", "torchrl")


def make_collector(run: Run, total_steps: int) -> Collector:
    """A TorchRL collector of one step per batch over the run's env and policy.

    One frame per batch: the policy that acts at step ``t`` has absorbed every
    update of the steps before ``t``, as Algorithms 3 and 4 require. The
    options skip the bookkeeping a one-step-at-a-time loop has no use for
    (trajectory ids, splitting, policy-output checks).
    """
    return Collector(
        run.env,
        run.policy if run.acting_policy is None else run.acting_policy,
        frames_per_batch=1,
        total_frames=int(total_steps),
        return_same_td=True,
        track_traj_ids=False,
        split_trajs=False,
        trust_policy=True,
        # The policy is a feed-forward MLP: no recurrent state, so the InitTracker TorchRL
        # offers to append would only add an unused "is_init" entry to every step. Opting
        # out keeps the env as built (and equal to the overlap loop's, which has no collector).
        auto_register_policy_transforms=False,
    )


class TrainingSteps:
    """The time steps of a training run, each with its updates made.

    Iterating yields ``(transition, info)`` per step: the step's tensordict
    (``s_t``, ``a_t``, and at ``"next"`` the feedback ``h_t`` and what the env
    returned) and :meth:`CoachUpdater.step`'s answer. Three drivers make the same
    steps and updates (``tests/test_overlapped_collector.py``, ``tests/test_recipe.py``):

    * ``collector="lean"`` (the default): :class:`~torchrl_coach.collectors.OverlappedCollector`
      with ``in_process=True``, the run's env stepped in this process after each step's
      updates. It yields the batches of TorchRL's ``Collector(frames_per_batch=1)`` without
      that collector's per-step work for a batch of one step; runs whose policy acting is
      not ``run.policy`` judged by ``run.teacher`` (HG-DAgger's) take TorchRL's collector;
    * ``collector="torchrl"``: TorchRL's collector of one step per batch
      (:func:`make_collector`), the updater called on each batch;
    * ``overlap=True``: :class:`~torchrl_coach.collectors.OverlappedCollector`, the env
      stepping in a child process while the updates of the same step run here; needs a
      second free core to be faster.
    """

    def __init__(
        self, run: Run, total_steps: int, *, overlap: bool = False, collector: str = "lean"
    ) -> None:
        settings.choice(collector, "collector", COLLECTORS)
        self.collector: BaseCollector
        if overlap and run.env_factory is None:
            raise ValueError("overlap=True needs run.env_factory to make the env in a worker.")
        lean = collector == "lean" and run.acting_policy is None
        if overlap or lean:
            # a simulated teacher's oracle runs beside the env it reads
            oracle = run.teacher.oracle if isinstance(run.teacher, SimulatedTeacher) else None
            base_env = run.env.base_env
            one_step = OverlappedCollector(
                run.env_factory if overlap else lambda: base_env,
                run.policy,
                run.teacher,
                total_frames=total_steps,
                on_step=run.updater.step,
                template=base_env.fake_tensordict(),
                oracle=oracle,
                in_process=not overlap,
            )
            self.collector = one_step
            self._steps = ((data, one_step.last_update) for data in one_step)
        else:
            self.collector = make_collector(run, total_steps)
            self._steps = ((data, run.updater.step(data)) for data in self.collector)

    def __iter__(self) -> Iterator[tuple[TensorDictBase, dict[str, Any]]]:
        return iter(self._steps)

    def shutdown(self) -> None:
        self._steps.close()
        self.collector.shutdown()


@torch.no_grad()
def evaluate(policy: TensorDictModule, env: EnvBase, episodes: int) -> dict[str, float]:
    """Runs ``episodes`` episodes without a teacher: success rate, return, length."""
    successes, returns, lengths = [], [], []
    max_steps = getattr(env, "max_episode_steps", 1000)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(max_steps, policy, break_when_any_done=True)
            successes.append(bool(rollout["next", "success"].any()))
            returns.append(float(rollout["next", "reward"].sum()))
            lengths.append(rollout.numel())
    return {
        "success_rate": sum(successes) / episodes,
        "return": sum(returns) / episodes,
        "episode_length": sum(lengths) / episodes,
    }


@torch.no_grad()
def evaluate_stacked(
    policy: StackedPolicy, envs: Sequence[EnvBase], episodes: int
) -> list[dict[str, float]]:
    """:func:`evaluate` of ``R`` runs at once: run ``r``'s policy in ``envs[r]``.

    Each env gets exactly the calls :func:`evaluate` makes on it (a reset, steps
    until done or its ``max_episode_steps``, the next episode's reset, ..., and
    nothing after the last episode), so an eval env kept across evaluations goes
    on as it would. At each time step the runs still evaluating act in one
    stacked forward (``policy.net``'s parameters, one ``baddbmm`` per layer);
    a run that has finished its ``episodes`` drops out of the batch.

    The stacked forward uses each weight in ``nn.Linear``'s layout
    (:meth:`~torchrl_coach.modules.stacked.StackedMLP.linear_layout`): on CPU
    its actions are those of each run's own module, bit for bit, when every
    layer has ``in * out >= 400`` (the thesis' policy on Meta-World), and so are
    the results (``tests/test_stacked_evaluation.py`` checks both). Smaller layers (KUKA's
    two actions) may round the last bit of an action otherwise, and the
    episodes then follow from slightly different actions.

    Returns:
        per run, :func:`evaluate`'s ``{"success_rate", "return", "episode_length"}``.
    """
    net = policy.net
    if len(envs) != net.num_runs:
        raise ValueError(f"{net.num_runs} stacked policies for {len(envs)} envs.")
    layout = net.linear_layout()
    rewards: list[list[torch.Tensor]] = [[] for _ in envs]
    successes: list[list[bool]] = [[] for _ in envs]
    returns: list[list[float]] = [[] for _ in envs]
    lengths: list[list[int]] = [[] for _ in envs]
    max_steps = [getattr(env, "max_episode_steps", 1000) for env in envs]
    tds = [env.reset() for env in envs]
    succeeded = [False] * len(envs)
    active, params = list(range(len(envs))), net.select(layout, None)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while active:
            inputs = [
                torch.stack([tds[r].get(k) for r in active]).unsqueeze(-2) for k in net.in_keys
            ]
            actions = net(params, *inputs).squeeze(-2)
            finished = []
            for i, r in enumerate(active):
                env = envs[r]
                td = env.step(tds[r].set(net.out_keys[0], actions[i]))
                rewards[r].append(td.get(("next", "reward")))
                succeeded[r] |= bool(td.get(("next", "success")).any())
                if len(rewards[r]) < max_steps[r] and not any(
                    bool(td.get(("next", key)).any()) for key in env.done_keys
                ):
                    tds[r] = step_mdp(td, keep_other=True, exclude_action=False)
                    continue
                # the episode's end: evaluate's sums, on the same float32 tensor shape
                successes[r].append(succeeded[r])
                returns[r].append(float(torch.stack(rewards[r]).sum()))
                lengths[r].append(len(rewards[r]))
                rewards[r], succeeded[r] = [], False
                if len(lengths[r]) < episodes:
                    tds[r] = env.reset()
                else:
                    finished.append(r)
            if finished:
                active = [r for r in active if r not in finished]
                params = net.select(layout, torch.tensor(active, dtype=torch.long))
    return [
        {
            "success_rate": sum(successes[r]) / episodes,
            "return": sum(returns[r]) / episodes,
            "episode_length": sum(lengths[r]) / episodes,
        }
        for r in range(len(envs))
    ]


CHECKPOINT_NAME = "checkpoint.pt"


def save_run_state(run: Run, run_dir: str | Path, counters: dict[str, Any]) -> Path:
    """The whole state of a run (networks, optimizers, buffer, teacher, counters), atomically."""
    return write_atomically(Path(run_dir) / CHECKPOINT_NAME, run_state_bytes(run, counters))


def run_state_bytes(run: Run, counters: dict[str, Any]) -> bytes:
    """:func:`save_run_state`'s file as bytes: the run as it is now, to be written later."""
    payload = {
        "updater": run.updater.state_dict(),
        "teacher": run.teacher.state_dict(),
        "buffer": run.buffer.state_dict() if run.buffer is not None else None,
        "counters": dict(counters),
    }
    return checkpoint_bytes(payload, run.meta)


def restore_run_state(run: Run, run_dir: str | Path) -> dict[str, Any]:
    """Loads :func:`save_run_state`'s checkpoint into ``run``; returns the counters.

    Refuses (``CheckpointError``) a checkpoint of another task, method,
    observation or network size.
    """
    payload, _ = load_checkpoint(Path(run_dir) / CHECKPOINT_NAME, expected_meta=run.meta)
    run.updater.load_state_dict(payload["updater"])
    run.teacher.load_state_dict(payload["teacher"])
    if run.buffer is not None:
        run.buffer.load_state_dict(payload["buffer"])
    return dict(payload["counters"])


def save_models(run: Run, run_dir: str | Path) -> Path:
    """The final policy and human model, loadable by :func:`load_policy`."""
    payload = {"policy": run.policy.state_dict()}
    if run.human_model is not None:
        payload["human_model"] = run.human_model.state_dict()
    return save_checkpoint(Path(run_dir) / "models.pt", payload, run.meta)


def load_policy(path: str | Path) -> tuple[TensorDictModule, TensorDictModule | None, dict]:
    """``(policy, human_model or None, meta)`` from a run folder or its ``models.pt``."""
    path = Path(path)
    if path.is_dir():
        path = path / "models.pt"
    payload, meta = load_checkpoint(path)
    policy = make_policy(
        meta["observation_dim"], meta["action_dim"], num_cells=meta["policy_cells"]
    )
    policy.load_state_dict(payload["policy"])
    human_model = None
    if "human_model" in payload:
        human_model = make_human_model(
            meta["observation_dim"], meta["action_dim"], num_cells=meta["human_model_cells"]
        )
        human_model.load_state_dict(payload["human_model"])
    return policy, human_model, meta
