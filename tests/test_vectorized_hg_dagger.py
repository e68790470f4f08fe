"""N HG-DAgger runs in one process (torchrl_coach.trainers.vectorized_hg_dagger) against the
single run (torchrl_coach.trainers.hg_dagger)."""

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from test_vectorized import (
    WEIGHTS_ATOL,
    AlwaysCorrects,
    config,
    decision_margin,
    eval_steps,
    float64,  # noqa: F401 (a fixture)
    train_seeds,
)

from torchrl_coach import SimulatedTeacher, make_correction_buffer, make_policy
from torchrl_coach.data.stacked import StackedCorrectionBuffer, sampling_generator
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.experiment import build_run, load_policy, make_collector
from torchrl_coach.runs.many_seeds import build_vectorized_run
from torchrl_coach.runs.tracking import read_scalars
from torchrl_coach.trainers.dagger import DAggerLearner
from torchrl_coach.trainers.hg_dagger import INTERVENED_KEY, LEARNER_ACTION_KEY, HGDAggerUpdater
from torchrl_coach.trainers.vectorized_hg_dagger import DATASET_KEYS, VectorizedHGDAggerUpdater

SEEDS = [3, 4, 5]


def updaters(b=3, batch_size=5, capacity=200):
    plain = []
    for s in SEEDS:
        torch.manual_seed(s)
        learner = DAggerLearner(
            make_policy(6, 4),
            make_correction_buffer(capacity, batch_size=batch_size),
            lr=1e-3,
            label_key="action",
        )
        plain.append(HGDAggerUpdater(learner, buffer_sampling_rate=b))
    policies = []
    generators = [sampling_generator(s, lambda: policies.append(make_policy(6, 4))) for s in SEEDS]
    dataset = StackedCorrectionBuffer(
        len(SEEDS), capacity, batch_size=batch_size, generators=generators, keys=DATASET_KEYS
    )
    vec = VectorizedHGDAggerUpdater(policies=policies, dataset=dataset, buffer_sampling_rate=b)
    rng = [sampling_generator(s, lambda: make_policy(6, 4)).get_state() for s in SEEDS]
    return plain, vec, rng


def scripted_steps(n, p_intervene=0.4):
    g = torch.Generator().manual_seed(321)
    for _ in range(n):
        yield TensorDict(
            {
                "observation": torch.randn(3, 6, generator=g),
                "action": torch.rand(3, 4, generator=g) * 2 - 1,
                INTERVENED_KEY: torch.rand(3, generator=g) < p_intervene,
            },
            batch_size=[3],
        )


def test_each_run_is_the_single_run(float64):  # noqa: F811
    plain, vec, rng = updaters()
    idle_checks = 0
    for td in scripted_steps(120):
        before = [p.clone() for p in vec.policy_net.params]
        info = vec.step(td)
        for r, updater in enumerate(plain):
            torch.set_rng_state(rng[r])  # the single run samples from the global RNG
            single = updater.step(td[r : r + 1])
            rng[r] = torch.get_rng_state()
            # Exact: the schedule and the sampled indices (generators in the same state).
            assert single["corrected"] == bool(info["corrected"][r])
            assert single["policy_batch_update"] == int(info["policy_batch_update"][r])
            assert torch.equal(vec.buffer.generators[r].get_state(), rng[r])
            if not single["policy_batch_update"]:  # no update: the same bits
                idle_checks += 1
                for p0, p1 in zip(before, vec.policy_net.params):
                    assert torch.equal(p0[r], p1[r])
    assert idle_checks > 20
    losses = vec.pop_losses()
    for r, updater in enumerate(plain):
        assert {k: int(v[r]) for k, v in vec.counts.items()} == updater.counts
        held, want = vec.buffer.run_contents(r), updater.dataset[:]
        assert len(want) == updater.counts["corrections"] > 30  # every intervention kept
        for key in DATASET_KEYS:
            assert torch.equal(held[key], want[key]), key
        # the mean of the same sums in another order: the bound of WEIGHTS_ATOL (test_vectorized)
        assert math.isclose(
            float(losses["loss_bc"][r]), updater.pop_losses()["loss_bc"], rel_tol=1e-9
        )
        for k, v in updater.learner.policy.state_dict().items():
            assert v.dtype == torch.float64
            torch.testing.assert_close(
                vec.policy_net.state_dict(r)[k], v, atol=WEIGHTS_ATOL, rtol=0
            )


def test_the_data_set_and_updater_are_checked():
    dataset = StackedCorrectionBuffer(2, 10, batch_size=2)  # a corrections buffer: s, a, h
    with pytest.raises(ValueError, match="must hold"):
        VectorizedHGDAggerUpdater(policies=[make_policy(6, 4)] * 2, dataset=dataset)
    dataset = StackedCorrectionBuffer(3, 10, batch_size=2, keys=DATASET_KEYS)
    with pytest.raises(ValueError, match="holds 3 runs"):
        VectorizedHGDAggerUpdater(policies=[make_policy(6, 4)] * 2, dataset=dataset)
    vec = VectorizedHGDAggerUpdater(
        policies=[make_policy(6, 4)] * 3, dataset=dataset, buffer_sampling_rate=2
    )
    with pytest.raises(ValueError, match="one time step of each of the 3"):
        vec.step(TensorDict(observation=torch.zeros(2, 6), batch_size=[2]))


# --- whole runs in Meta-World ----------------------------------------------------------
def plain_trace(cfg, steps):
    """The single run's first t* steps (t* <= steps), t* the first step where P_h lets the
    teacher intervene and some dimension's |a* - a| lies within decision_margin of epsilon:
    there the vectorized run, whose actions differ by rounding, may decide the other way."""
    run = build_run(cfg)
    collector = make_collector(run, steps)
    teacher = run.teacher
    gate = SimulatedTeacher(
        AlwaysCorrects(), alpha=teacher.alpha, tau=teacher.tau, epsilon=teacher.epsilon,
        seed=int(cfg.seed),
    )  # fmt: skip
    oracle = run.acting_policy.oracle
    actions, intervened, episode_ends = [], [], 0
    for t, data in enumerate(collector):
        if gate(TensorDict(action=data[LEARNER_ACTION_KEY], batch_size=data.batch_size)).any():
            distance = (oracle.last_action - data[LEARNER_ACTION_KEY]).abs()
            if bool(((distance - teacher.epsilon).abs() <= decision_margin(t)).any()):
                break
        run.updater.step(data)
        actions.append(data[LEARNER_ACTION_KEY].reshape(-1).clone())
        intervened.append(bool(data[INTERVENED_KEY].any()))
        episode_ends += int(data["next", "done"].any())
    collector.shutdown()
    return torch.stack(actions), torch.tensor(intervened), episode_ends, run


def test_seeds_match_their_plain_runs():
    common = ["method=hg_dagger", "env.max_episode_steps=100"]
    seeds, steps = [7, 8], 250
    plains = [plain_trace(config(*common, f"seed={s}"), steps) for s in seeds]
    decided = [len(p[0]) for p in plains]
    run = build_vectorized_run(config(*common, "seed=7", f"num_seeds={len(seeds)}"))
    td = run.env.reset()
    actions, intervened, snapshots = [], [], {}
    for t in range(max(decided)):
        td = run.acting_policy(td)
        data, td = run.env.step_and_maybe_reset(td)
        run.updater.step(data)
        actions.append(data[LEARNER_ACTION_KEY].clone())
        intervened.append(data[INTERVENED_KEY].clone())
        if t + 1 in decided:
            snapshots[t + 1] = copy.deepcopy(
                {
                    "counts": run.updater.counts,
                    "policy": [run.updater.policy_net.state_dict(r) for r in range(len(seeds))],
                }
            )
    run.close()
    actions, intervened = torch.stack(actions, 1), torch.stack(intervened, 1)
    for r, (want_actions, want_intervened, episode_ends, plain) in enumerate(plains):
        t_star, snapshot = decided[r], snapshots[decided[r]]
        # past an episode's end and its reset, with dozens of updates (measured on an AMD
        # EPYC: t* = 187 and 243, with 145 and 200 updates)
        assert t_star > 100 and episode_ends >= 1, (seeds[r], t_star)
        assert torch.equal(intervened[r, :t_star], want_intervened)
        # The tolerances of test_vectorized.test_seeds_match_their_plain_runs, on the same
        # argument (float32, a closed loop; one Adam step made or missed moves a weight by
        # about lr = 1e-3 and an action by up to 0.4).
        torch.testing.assert_close(actions[r, :25], want_actions[:25], atol=1e-5, rtol=0)
        torch.testing.assert_close(actions[r, :t_star], want_actions, atol=5e-3, rtol=0)
        assert {k: int(v[r]) for k, v in snapshot["counts"].items()} == plain.updater.counts
        assert plain.updater.counts["updates"] > 10 and want_intervened.any()
        for k, v in plain.policy.state_dict().items():
            torch.testing.assert_close(snapshot["policy"][r][k], v, atol=1e-3, rtol=0)


def test_recipe_with_several_seeds_and_resume(tmp_path):
    common = ["method=hg_dagger", "num_seeds=2", "seed=3", "eval_interval=100", "eval_episodes=1"]
    train_seeds(tmp_path, *common, "total_steps=200", "env.max_episode_steps=100")
    assert eval_steps(tmp_path) == [(100, 3), (100, 4), (200, 3), (200, 4)]
    for seed in (3, 4):
        evals = read_scalars(tmp_path / f"seed_{seed}", prefix="eval/")
        # D keeps every intervention; interventions are logged as corrections
        assert 0 < evals[200]["cumulative_corrections"] == evals[200]["buffer_size"] <= 200
        assert "loss_bc" in evals[200]
        policy, human_model, meta = load_policy(tmp_path / f"seed_{seed}")
        assert meta["method"] == "hg_dagger" and human_model is None
    before, _ = load_checkpoint(tmp_path / "checkpoint.pt")
    train_seeds(tmp_path / "hydra", f"resume={tmp_path}", "total_steps=300")
    assert [s for s, _ in eval_steps(tmp_path)] == [100, 100, 200, 200, 300, 300]
    after, _ = load_checkpoint(tmp_path / "checkpoint.pt")
    assert after["step"] == 300 and after["updater"]["t"] == 300
    held = torch.tensor(after["updater"]["buffer"]["len"])
    grew = held - torch.tensor(before["updater"]["buffer"]["len"])
    assert bool((grew > 0).all()) and bool((grew <= 100).all())  # D went on from the checkpoint
    assert torch.equal(held, after["updater"]["counts"]["corrections"])


def test_a_restored_data_set_grows_only_where_nothing_was_dropped():
    small = StackedCorrectionBuffer(2, 4, batch_size=1, keys=DATASET_KEYS)
    for t in range(3):  # run 0 gets 3 entries, run 1 one
        runs = torch.tensor([0, 1] if t == 0 else [0])
        small.add(runs, {"observation": torch.full((len(runs), 6), float(t)),
                         "action": torch.full((len(runs), 4), float(t))})  # fmt: skip
    large = StackedCorrectionBuffer(2, 10, batch_size=1, keys=DATASET_KEYS)
    large.load_state_dict(small.state_dict())
    large.add(torch.tensor([0]), {"observation": torch.full((1, 6), 9.0),
                                  "action": torch.full((1, 4), 9.0)})  # fmt: skip
    assert large.lengths().tolist() == [4, 1]
    assert large.run_contents(0)["observation"][:, 0].tolist() == [0.0, 1.0, 2.0, 9.0]
    assert large.storage["observation"].shape == (2, 10, 6)
    with pytest.raises(ValueError, match="can only grow"):  # shrinking drops entries
        StackedCorrectionBuffer(2, 3, batch_size=1, keys=DATASET_KEYS).load_state_dict(
            large.state_dict()
        )
    small.add(torch.tensor([0]), {"observation": torch.zeros(1, 6), "action": torch.zeros(1, 4)})
    with pytest.raises(ValueError, match="none is full"):  # run 0 is full: it may have dropped
        large.load_state_dict(small.state_dict())
