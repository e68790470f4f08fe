"""DAgger (Algorithm 1) against its pseudocode, on a small fake env and oracle, and its recipe."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_coach import make_policy
from torchrl_coach.teachers.simulated import Oracle
from torchrl_coach.trainers.dagger import (
    EXPERT_ACTED_KEY,
    EXPERT_ACTION_KEY,
    BestOnValidation,
    DAggerLearner,
    DAggerSettings,
    ExpertLabelTransform,
    MixturePolicy,
    dagger_beta,
    make_aggregate_dataset,
    run_dagger,
)


class CounterEnv(EnvBase):
    """``state = [episode, t]``; an episode lasts ``length`` steps; the action is ignored."""

    def __init__(self, length: int = 7) -> None:
        super().__init__(batch_size=torch.Size([]))
        self.length = length
        self.observation_spec = Composite(
            observation=Unbounded((2,)),
            state=Unbounded((2,), dtype=torch.float64),
            success=Unbounded((1,), dtype=torch.bool),
        )
        self.action_spec = Bounded(-1.0, 1.0, (2,))
        self.reward_spec = Unbounded((1,))
        self.episode, self.t = -1, 0

    def _obs(self) -> TensorDict:
        state = torch.tensor([self.episode, self.t], dtype=torch.float64)
        return TensorDict(
            observation=state.float(), state=state, success=torch.tensor([False]), batch_size=[]
        )

    def _reset(self, tensordict=None, **kwargs):
        self.episode, self.t = self.episode + 1, 0
        out = self._obs()
        out.update(done=torch.tensor([False]), terminated=torch.tensor([False]))
        return out

    def _step(self, tensordict):
        self.t += 1
        out = self._obs()
        end = torch.tensor([self.t >= self.length])
        out.update(reward=torch.zeros(1), done=end, terminated=end)
        return out

    def _set_seed(self, seed):
        pass


class CountingOracle(Oracle):
    """``pi*(s) = [episode / 100, t / 100]``; counts its calls and episode starts."""

    def __init__(self) -> None:
        self.calls, self.resets = 0, 0

    @staticmethod
    def label(state: torch.Tensor) -> torch.Tensor:
        return (state / 100).float()

    def action(self, tensordict):
        self.calls += 1
        return self.label(tensordict.get("state"))

    def reset(self, mask=None):
        self.resets += 1


def labelled_env(length=7):
    oracle = CountingOracle()
    return TransformedEnv(CounterEnv(length), ExpertLabelTransform(oracle)), oracle


# --- beta -------------------------------------------------------------------------------
def test_beta_is_one_at_the_first_iteration_then_follows_the_schedule():
    # line 2 (pi_hat_1 = pi*) makes pi_1 the expert in both versions; line 8 after that
    assert [dagger_beta(i, 0.5, "decay") for i in range(1, 6)] == [1, 0.5, 0.25, 0.125, 0.0625]
    assert [dagger_beta(i, 0.3, "constant") for i in range(1, 4)] == [1, 0.3, 0.3]
    assert [dagger_beta(i, 0.0, "constant") for i in range(1, 4)] == [1, 0, 0]  # simple version
    with pytest.raises(ValueError, match="count from 1"):
        dagger_beta(0, 0.5, "decay")
    with pytest.raises(ValueError, match="beta schedule"):
        dagger_beta(2, 0.5, "linear")


# --- the expert's labels ----------------------------------------------------------------
def test_every_state_the_env_emits_carries_the_expert_label():
    env, oracle = labelled_env(length=3)
    check_env_specs(env)
    oracle.calls = oracle.resets = 0
    rollout = env.rollout(8, break_when_any_done=False)
    # the state s_t each step acts in, and the next state, carry pi*(s)
    torch.testing.assert_close(
        rollout[EXPERT_ACTION_KEY], CountingOracle.label(rollout["state"]), rtol=0, atol=0
    )
    torch.testing.assert_close(
        rollout["next", EXPERT_ACTION_KEY],
        CountingOracle.label(rollout["next", "state"]),
        rtol=0,
        atol=0,
    )
    # 8 steps: episodes start at steps 1, 4, 7 (three resets); one label per state emitted
    assert oracle.resets == 3
    assert oracle.calls == 3 + 8


# --- pi_i = beta_i pi* + (1 - beta_i) pi_hat_i ------------------------------------------------
@pytest.mark.parametrize("beta", [0.0, 0.3, 1.0])
def test_the_mixture_executes_one_of_the_two_actions_per_step(beta):
    torch.manual_seed(0)
    policy = make_policy(2, 2)
    mixture = MixturePolicy(policy, beta=beta, seed=1)
    n = 4000
    td = TensorDict(
        observation=torch.randn(n, 2), **{EXPERT_ACTION_KEY: torch.rand(n, 2)}, batch_size=[n]
    )
    out = mixture(td.clone())
    learner = policy(td.clone())["action"]
    expert = out[EXPERT_ACTED_KEY]
    # a per-step choice, never an average: each action is exactly one of the two
    assert torch.equal(out["action"][expert], td[EXPERT_ACTION_KEY][expert])
    assert torch.equal(out["action"][~expert], learner[~expert])
    share = expert.float().mean().item()
    if beta in (0.0, 1.0):
        assert share == beta
    else:  # binomial(n, beta): 5 standard deviations
        assert abs(share - beta) < 5 * math.sqrt(beta * (1 - beta) / n)


# --- lines 3-14 -------------------------------------------------------------------------
def test_run_dagger_follows_algorithm_1_line_by_line():
    torch.manual_seed(0)
    env, _ = labelled_env(length=7)
    policy = make_policy(2, 2)
    N, T, batch, epochs = 4, 10, 4, 2
    settings = DAggerSettings(
        iterations=N,
        steps_per_iteration=T,
        beta=0.5,
        beta_schedule="decay",
        epochs=epochs,
        validation_episodes=1,
    )
    dataset = make_aggregate_dataset(N * T, batch_size=batch)
    learner = DAggerLearner(policy, dataset, lr=1e-3, epochs=epochs)
    mixture = MixturePolicy(policy, seed=3)
    events, rollouts = [], []
    weights = {"trained": [p.detach().clone() for p in policy.parameters()]}

    def after_collect(i, beta, rollout):
        events.append(("collect", i, beta, len(dataset), learner.counts["updates"]))
        rollouts.append(rollout)
        # pi_hat_i acted during the iteration: the weights are those of the last training
        for p, q in zip(policy.parameters(), weights["trained"], strict=True):
            assert torch.equal(p, q)
        assert rollout.numel() == T  # line 10: T steps
        assert rollout["state"][0, 1] == 0  # from a fresh episode
        acted = rollout[EXPERT_ACTED_KEY]
        if i == 1:  # pi_1 = pi_hat_1 = pi*: only the expert acts
            assert bool(acted.all())
            assert torch.equal(rollout["action"], rollout[EXPERT_ACTION_KEY])
        with torch.no_grad():
            learner_action = policy(rollout.select("observation").clone())["action"]
        # one row at a time in the rollout, all rows at once here: the matrix products
        # round differently, by a few float32 ulps of values below 1
        torch.testing.assert_close(
            rollout["action"][~acted], learner_action[~acted], rtol=0, atol=1e-6
        )
        assert bool((~acted).any()) or i == 1

    def after_train(i, beta, rollout, loss):
        events.append(("train", i, beta, len(dataset), learner.counts["updates"]))
        weights["trained"] = [p.detach().clone() for p in policy.parameters()]
        assert math.isfinite(loss)

    run_dagger(
        env, mixture, learner, settings, after_collect=after_collect, after_train=after_train
    )

    updates, expected = 0, []
    for i in range(1, N + 1):
        beta = 1.0 if i == 1 else 0.5 ** (i - 1)
        expected.append(("collect", i, beta, (i - 1) * T, updates))
        # line 13: epochs passes over D of i T entries, ceil(i T / batch) mini-batches each
        updates += epochs * math.ceil(i * T / batch)
        expected.append(("train", i, beta, i * T, updates))  # line 12: D grew by T
    assert events == expected
    # D is the union of every iteration's visited states with the expert's labels of them
    visited = torch.cat([r["observation"] for r in rollouts])
    stored = dataset[:]
    assert torch.equal(stored["observation"], visited)
    torch.testing.assert_close(
        stored["action"],
        CountingOracle.label(torch.cat([r["state"] for r in rollouts])),
        rtol=0,
        atol=0,
    )
    assert learner.counts == {"labels": N * T, "updates": updates, "iterations": N}


def test_training_on_the_aggregate_regresses_onto_the_expert():
    torch.manual_seed(0)
    policy = make_policy(2, 2)
    dataset = make_aggregate_dataset(200, batch_size=20)
    obs = torch.rand(200, 2)
    labels = torch.stack([obs[:, 0] * 0.5, -obs[:, 1] * 0.5], -1)
    data = TensorDict(observation=obs, **{EXPERT_ACTION_KEY: labels}, batch_size=[200])
    learner = DAggerLearner(policy, dataset, lr=1e-2, epochs=30)
    learner.aggregate(data)
    with torch.no_grad():
        before = ((policy.module(obs) - labels) ** 2).mean()
    learner.train()
    with torch.no_grad():
        after = ((policy.module(obs) - labels) ** 2).mean()
    assert after < 0.1 * before
    # the loss trained the policy's own parameters, not a copy
    assert {p.data_ptr() for p in learner.loss.parameters()} == {
        p.data_ptr() for p in policy.parameters()
    }


def test_best_on_validation_keeps_the_best_and_the_later_on_a_tie():
    policy = make_policy(2, 2)
    best = BestOnValidation()
    assert best.offer(2, (0.4, -100.0), policy)
    with torch.no_grad():
        next(policy.parameters()).add_(1.0)
    assert not best.offer(3, (0.2, -50.0), policy)  # lower success: kept the first
    assert not best.offer(3, (0.4, -120.0), policy)  # as often, but slower
    assert best.index == 2
    assert best.offer(4, (0.4, -100.0), policy)  # a tie: the later network
    assert best.index == 4
    assert torch.equal(best.state["module.0.weight"], policy.state_dict()["module.0.weight"])
