"""N independent runs in one process (torchrl_coach.trainers.vectorized) against the single run."""

import copy
import math
import os
import sys
from pathlib import Path

import forked
import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from torchrl_coach import CoachUpdater, make_correction_buffer, make_human_model, make_policy
from torchrl_coach.data.stacked import StackedCorrectionBuffer, sampling_generator
from torchrl_coach.modules.stacked import StackedMLP
from torchrl_coach.objectives.human_model import human_model_loss
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.experiment import build_run, load_policy, make_collector, validate_config
from torchrl_coach.runs.many_seeds import build_vectorized_run
from torchrl_coach.runs.results import evaluations, find_runs
from torchrl_coach.runs.tracking import AGGREGATE_PREFIX, read_scalars
from torchrl_coach.teachers.simulated import Oracle, SimulatedTeacher
from torchrl_coach.trainers.masked_adam import MaskedAdam
from torchrl_coach.trainers.vectorized import VectorizedCoachUpdater

ROOT = Path(__file__).resolve().parents[1]


def config(*overrides):
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        return compose("train", overrides=list(overrides))


# --- pieces ---------------------------------------------------------------------------
def test_masked_adam_is_torch_adam_per_run_and_leaves_the_others_alone():
    torch.manual_seed(0)
    runs, shapes = 4, [(3, 5), (5,)]
    params = [torch.randn(runs, *s) for s in shapes]
    singles = [[p[r].clone().requires_grad_() for p in params] for r in range(runs)]
    opts = [torch.optim.Adam(ps, lr=1e-2, fused=True) for ps in singles]
    masked = MaskedAdam(params, lr=1e-2)
    for step in range(6):
        chosen = [r for r in range(runs) if (r + step) % 3 != 0]
        grads = [torch.randn(len(chosen), *s) for s in shapes]
        before = [p.clone() for p in params], copy.deepcopy(masked.state_dict())
        masked.step(torch.tensor(chosen), grads)
        for pos, r in enumerate(chosen):
            for p, g in zip(singles[r], grads):
                p.grad = g[pos].clone()
            opts[r].step()
        for r in range(runs):
            for j, p in enumerate(params):
                # the same fused kernel on the same numbers: bit-identical to torch.optim.Adam
                assert torch.equal(p[r], singles[r][j].detach())
                if r not in chosen:  # untouched, moments and step count included
                    assert torch.equal(p[r], before[0][j][r])
                    assert torch.equal(masked.exp_avg[j][r], before[1]["exp_avg"][j][r])
                    assert torch.equal(masked.exp_avg_sq[j][r], before[1]["exp_avg_sq"][j][r])
    for r in range(runs):
        assert float(masked.steps[r]) == float(opts[r].state[singles[r][0]]["step"])


def test_stacked_buffer_samples_what_the_single_run_buffer_samples():
    seeds, capacity, batch = [3, 4], 7, 5
    singles = [make_correction_buffer(capacity, batch_size=batch) for _ in seeds]
    stacked = StackedCorrectionBuffer(
        2, capacity, batch_size=batch, generators=[sampling_generator(s) for s in seeds]
    )
    rng_states = [sampling_generator(s).get_state() for s in seeds]  # the single runs' global RNG
    for i in range(12):  # past the capacity: first in, first out
        data = TensorDict(
            observation=torch.full((2, 6), float(i)) + torch.tensor([[0.0], [100.0]]),
            action=torch.zeros(2, 4),
            feedback=torch.ones(2, 4),
            batch_size=[2],
        )
        runs = torch.tensor([0, 1]) if i % 3 else torch.tensor([1])
        stacked.add(runs, data[runs])
        for r in runs.tolist():
            singles[r].add(data[r])
        ready = [r for r in range(2) if len(singles[r])]
        got = stacked.sample(torch.tensor(ready))
        for pos, r in enumerate(ready):
            torch.set_rng_state(rng_states[r])
            want = singles[r].sample()
            rng_states[r] = torch.get_rng_state()
            assert torch.equal(got["observation"][pos], want["observation"])
    assert stacked.lengths().tolist() == [len(b) for b in singles] == [capacity, capacity]


def test_the_capacity_changes_nothing_until_the_buffer_fills():
    # Why a short training is the same run at K = 15000 and K = 30000 (docs/robustness.md):
    # the sampler draws from the stored rows only, with the same generator draws.
    small, large = (
        StackedCorrectionBuffer(
            2, k, batch_size=3, generators=[sampling_generator(s) for s in (5, 6)]
        )
        for k in (8, 16)
    )
    same = []
    for i in range(12):
        data = TensorDict(
            observation=torch.full((2, 6), float(i)),
            action=torch.zeros(2, 4),
            feedback=torch.ones(2, 4),
            batch_size=[2],
        )
        for buffer in (small, large):
            buffer.add(torch.tensor([0, 1]), data)
        batches = [b.sample(torch.tensor([0, 1]))["observation"] for b in (small, large)]
        same.append(torch.equal(*batches))
    # the first 8 writes fit both; from the 9th on the small one has dropped its oldest rows
    assert all(same[:8]) and not all(same[8:])


def test_per_run_loss_is_the_single_run_loss():
    def per_run_loss(predicted, target):  # the loss of each of the stacked runs
        return human_model_loss(predicted, target, run_dims=1)

    predicted, target = torch.randn(5, 20, 4), torch.randn(5, 20, 4)
    want = torch.stack([human_model_loss(p, t) for p, t in zip(predicted, target)])
    assert torch.equal(per_run_loss(predicted, target), want)
    assert torch.equal(
        per_run_loss(predicted[:, :1], target[:, :1])[2],
        human_model_loss(predicted[2, :1], target[2, :1]),
    )


def test_stacked_mlp_matches_the_modules():
    torch.manual_seed(0)
    models = [make_human_model(6, 4) for _ in range(3)]
    net = StackedMLP(models)
    obs, act = torch.randn(3, 20, 6), torch.rand(3, 20, 4)
    out = net(net.params, obs, act)
    for r, m in enumerate(models):
        want = m(TensorDict(observation=obs[r], action=act[r], batch_size=[20]))
        torch.testing.assert_close(out[r], want["predicted_feedback"])
        for k, v in net.state_dict(r).items():
            assert torch.equal(v, m.state_dict()[k])


# --- the updater on a scripted stream of steps ------------------------------------------
SEEDS = [3, 4, 5]


def updaters(method, b=3, batch_size=5, human_model_feedback="continuous"):
    plain = []
    for s in SEEDS:
        torch.manual_seed(s)
        policy, human_model = make_policy(6, 4), make_human_model(6, 4)
        plain.append(
            CoachUpdater(
                method,
                policy=policy,
                human_model=human_model,
                buffer=None
                if method == "coach"
                else make_correction_buffer(50, batch_size=batch_size),
                error_magnitude=0.1,
                buffer_sampling_rate=b,
                human_model_feedback=human_model_feedback,
            )
        )
    policies, human_models = [], []

    def build():
        policies.append(make_policy(6, 4))
        human_models.append(make_human_model(6, 4))

    generators = [sampling_generator(s, build) for s in SEEDS]
    vec = VectorizedCoachUpdater(
        method,
        policies=policies,
        human_models=human_models,
        buffer=StackedCorrectionBuffer(
            len(SEEDS), 50, batch_size=batch_size, generators=generators
        ),
        error_magnitude=0.1,
        buffer_sampling_rate=b,
        human_model_feedback=human_model_feedback,
    )
    rng = [sampling_generator(s, build).get_state() for s in SEEDS]
    return plain, vec, rng


def scripted_steps(n, p_feedback=0.5):
    g = torch.Generator().manual_seed(123)
    for _ in range(n):
        td = TensorDict(
            observation=torch.randn(3, 6, generator=g),
            action=torch.rand(3, 4, generator=g) * 2 - 1,
            batch_size=[3],
        )
        h = torch.randint(-1, 2, (3, 4), generator=g).float()
        td["next", "feedback"] = h * (torch.rand(3, 1, generator=g) < p_feedback)
        yield td


def snapshot(vec):
    nets = [vec.policy_net] + ([vec.human_model_net] if vec.human_model_net else [])
    opts = [vec.policy_optimizer] + (
        [vec.human_model_optimizer] if vec.human_model_optimizer else []
    )
    return [[p.clone() for p in n.params] for n in nets], [
        copy.deepcopy(o.state_dict()) for o in opts
    ]


@pytest.fixture
def float64():
    """Both paths in float64 (see the tolerance below); the default dtype is restored after."""
    before = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(before)


# The vectorized and the single run do the same arithmetic in another order (a batched
# matrix product over the stacked runs against one matrix product per run), so their
# results differ by rounding, the size of which the CPU's kernels decide. The bound:
# a gradient entry is a sum of at most k = 512 products (the human model's width), so
# the two orders give it within k*u*sum|terms| (Higham, u the unit roundoff). Adam
# divides the gradient by its running RMS, so a step of lr changes by that relative
# difference times A = sum|terms| / |gradient| (how much the sum cancels). Over n
# updates a weight drifts at most n * lr * k * u * A. With float64 (u = 2**-53 = 1.1e-16),
# n <= 240 updates of one network (a single and a batch update per step, 120 steps) and
# lr = 1e-3: n * lr * k * u = 1.4e-14 per unit of A, so WEIGHTS_ATOL = 1e-9 holds up to
# A = 7e4 (a sum cancelling in its first 4-5 digits). In float32 (u = 6e-8) the same A
# would give 1e-5: an Intel Xeon's kernels hit 1.3e-5 on one of 262144 weights, which is
# why this comparison runs in float64. An error of the algorithm (another run's sample,
# a missing or extra update) moves weights by about lr = 1e-3 per step, 1e6 times the bound.
# The losses are means of the same sums: relative 1e-9 is the same bound.
WEIGHTS_ATOL = 1e-9


# With human_model_feedback="rounded" the labels round(H) jump where H crosses +-0.5; the two
# orders give H within about 1e-13 of each other here (the bound above, on outputs of
# networks whose weights agree to it), so they could round apart only for an H within
# 1e-13 of +-0.5: for the 4 x 5 labels of each of some 500 batch updates, drawn from a
# density of order 1, a chance of order 1e-9.
@pytest.mark.parametrize(
    "method, human_model_feedback",
    [("bd_coach", "continuous"), ("bd_coach", "rounded"), ("d_coach", "continuous"),
     ("coach", "continuous")],
)  # fmt: skip
def test_each_run_is_the_single_run(method, human_model_feedback, float64):
    plain, vec, rng = updaters(method, human_model_feedback=human_model_feedback)
    untouched_checks = 0
    for td in scripted_steps(120):
        before = snapshot(vec)
        info = vec.step(td)
        for r, updater in enumerate(plain):
            torch.set_rng_state(rng[r])  # the single run samples from the global RNG
            single = updater.step(td[r])
            rng[r] = torch.get_rng_state()
            # Exact: the schedule, and the sampled indices (the same number of draws
            # from generators in the same state give the same indices).
            assert single["single_update"] == bool(info["single_update"][r])
            assert single["human_model_update"] == bool(info["human_model_update"][r])
            assert single["policy_batch_update"] == int(info["policy_batch_update"][r])
            assert torch.equal(vec.buffer.generators[r].get_state(), rng[r])
        idle = ~(info["single_update"] | (info["policy_batch_update"] > 0))
        after = snapshot(vec)
        for r in idle.nonzero().squeeze(-1).tolist():  # no update: the same bits, Adam included
            untouched_checks += 1
            for p0, p1 in zip(sum(before[0], []), sum(after[0], [])):
                assert torch.equal(p0[r], p1[r])
            for o0, o1 in zip(before[1], after[1]):
                assert torch.equal(o0["steps"][:, r], o1["steps"][:, r])
                for key in ("exp_avg", "exp_avg_sq"):
                    for m0, m1 in zip(o0[key], o1[key]):
                        assert torch.equal(m0[r], m1[r])
    assert untouched_checks > 5
    losses = vec.pop_losses()
    for r, updater in enumerate(plain):
        assert {k: int(v[r]) for k, v in vec.counts.items()} == updater.counts
        if method != "coach":  # COACH keeps no corrections buffer
            # Exact: the corrections each run holds (it went past K = 50: first in, first out).
            held, want = vec.buffer.run_contents(r), updater.buffer[:]
            assert len(want) == 50
            for key in ("observation", "action", "feedback"):
                assert torch.equal(held[key], want[key]), key
        for k, v in updater.pop_losses().items():
            assert math.isclose(float(losses[k][r]), v, rel_tol=1e-9), k
        for k, v in updater.policy.state_dict().items():
            assert v.dtype == torch.float64
            torch.testing.assert_close(
                vec.policy_net.state_dict(r)[k], v, atol=WEIGHTS_ATOL, rtol=0
            )
        if method == "bd_coach":
            for k, v in updater.human_model.state_dict().items():
                torch.testing.assert_close(
                    vec.human_model_net.state_dict(r)[k], v, atol=WEIGHTS_ATOL, rtol=0
                )


# --- whole runs in Meta-World ----------------------------------------------------------
class AlwaysCorrects(Oracle):
    """An oracle far from every action: its teacher gives feedback exactly where P_h lets it."""

    def action(self, tensordict):
        return tensordict["action"] + 10.0


def decision_margin(step: int) -> float:
    """delta: a bound on |(a_oracle - a)_vectorized - (a_oracle - a)_plain| up to ``step``.

    The test bounds the action drift of the vectorized run by D(25) = 1e-5 over the first
    25 steps (rounding only) and by D(300) = 5e-3 over 300 steps. In between, the closed loop
    amplifies a difference by a roughly constant factor per step (the action moves the
    state, the state the next action and the data of the next update), so the drift up to
    step t is bounded by the geometric interpolation D(t) = 1e-5 * 500 ** ((t - 25) / 275).
    The oracle's raw command is a gain times the distance of the hand to its target, and the
    hand moves by action / 100 per step, so the oracle's drift follows the hand's, itself the
    accumulated action drift over the last steps: D(t) bounds it as well. delta = 2 D(t)
    (measured on an Intel Xeon, seeds 7-10: the drift of a_oracle - a reaches 6e-7 by step
    25, 2.3e-5 by step 100, 1.2e-4 by step 193, against 2 D = 2e-5, 1.1e-4, 9e-4).
    """
    return 2 * 1e-5 * 500 ** (max(step - 25, 0) / 275)


def plain_trace(cfg, steps):
    """The plain run's first t* steps (t* <= steps), t* the first step where P_h gives feedback
    and some dimension's |a_oracle - a| lies within decision_margin of epsilon: there the
    threshold may decide the other way in the vectorized run, whose action and oracle's
    action differ by rounding, and from then on the two closed loops legitimately diverge.
    """
    run = build_run(cfg)
    collector = make_collector(run, steps)
    teacher = run.teacher
    gate = SimulatedTeacher(
        AlwaysCorrects(),
        alpha=teacher.alpha,
        tau=teacher.tau,
        epsilon=teacher.epsilon,
        seed=int(cfg.seed),
    )
    actions, feedback, losses, episode_ends = [], [], [], 0
    for t, data in enumerate(collector):
        # Where P_h gives no feedback the threshold decides nothing (h = 0 either way).
        if gate(data).any():
            distance = (teacher.oracle.action(data) - data["action"]).abs()
            if bool(((distance - teacher.epsilon).abs() <= decision_margin(t)).any()):
                break
        run.updater.step(data)
        actions.append(data["action"].reshape(-1).clone())
        feedback.append(data["next", "feedback"].reshape(-1).clone())
        losses.append(run.updater.pop_losses())
        episode_ends += int(data["next", "done"].any())
    collector.shutdown()
    return torch.stack(actions), torch.stack(feedback), losses, episode_ends, run


def vectorized_trace(cfg, steps, snapshot_at):
    """Actions, feedback, per-step losses, and counts and weights after ``snapshot_at`` steps."""
    run = build_vectorized_run(cfg)
    td = run.env.reset()
    actions, feedback, losses, snapshots = [], [], [], {}
    for t in range(steps):
        td = run.updater.policy(td)
        data, td = run.env.step_and_maybe_reset(td)
        run.updater.step(data)
        actions.append(data["action"].clone())
        feedback.append(data["next", "feedback"].clone())
        losses.append(run.updater.pop_losses())
        if t + 1 in snapshot_at:
            snapshots[t + 1] = copy.deepcopy(
                {
                    "counts": run.updater.counts,
                    "policy": [run.updater.policy_net.state_dict(r) for r in range(len(run.seeds))],
                    "human_model": [
                        run.updater.human_model_net.state_dict(r) for r in range(len(run.seeds))
                    ]
                    if run.updater.human_model_net is not None
                    else None,
                }
            )
    run.close()
    return torch.stack(actions, 1), torch.stack(feedback, 1), losses, snapshots


def mean_losses(losses, run=None):
    """Mean of each loss over the steps that made that update (per-step means, both traces)."""
    sums, counts = {}, {}
    for step in losses:
        for k, v in step.items():
            v = float(v if run is None else v[run])
            if not math.isnan(v):
                sums[k], counts[k] = sums.get(k, 0.0) + v, counts.get(k, 0) + 1
    return {k: sums[k] / counts[k] for k in sums}


@pytest.mark.parametrize(
    "num_seeds, method, steps",
    [(1, "bd_coach", 200), (4, "bd_coach", 300), (4, "d_coach", 300), (4, "coach", 300)],
)
def test_seeds_match_their_plain_runs(num_seeds, method, steps):
    # max_episode_steps=100: several episodes, ending at different steps in different seeds
    common = [f"method={method}", "env.max_episode_steps=100", "seed=7"]
    seeds = [7 + r for r in range(num_seeds)]
    plains = [plain_trace(config(*common[:-1], f"seed={seed}"), steps) for seed in seeds]
    decided = [len(p[0]) for p in plains]  # t* per seed
    actions, feedback, vec_losses, snapshots = vectorized_trace(
        config(*common, f"num_seeds={num_seeds}"), max(decided), set(decided)
    )
    for r, (want_actions, want_feedback, losses, episode_ends, plain) in enumerate(plains):
        t_star, snapshot = decided[r], snapshots[decided[r]]
        # t* > 100 = max_episode_steps: the comparison covers an episode's end and the reset,
        # about ten batch updates (b = 10) and dozens of single updates. It holds because
        # decision_margin stays below 1.1e-4 up to step 100, and the plain run's distances
        # |a_oracle - a| come that close to epsilon only about once in 10^4 dimension-steps
        # (measured on an Intel Xeon, seeds 7-10: t* = 222, 193, 243, 188 for bd_coach,
        # 218, 151, 159, 263 for d_coach; seed 7 alone reaches the 200 steps).
        assert t_star > 100 and episode_ends >= 1, (seeds[r], t_star)
        # the teacher saw the same steps: exact up to t*, where its decisions are not
        # within rounding of epsilon
        assert torch.equal(feedback[r, :t_star], want_feedback)
        # float32 here (the recipe's dtype) and a closed loop: rounding differences in the
        # weights change the actions, hence the simulator's states, hence the data of later
        # updates, so no a-priori bound as for WEIGHTS_ATOL exists. The tolerances instead
        # separate rounding from the smallest error of the algorithm, one Adam step made
        # or missed: it moves every weight it touches by about lr = 1e-3, and an action
        # tanh(W3 tanh(W2 tanh(W1 s))) by up to (|s|_1 + 256 + 128) * lr = 0.4. Weights:
        # atol 1e-3 = lr (measured on an Intel Xeon: 6.4e-5). Actions: 5e-3 = 1/80 of one
        # step (measured: 5.4e-4). The first 25 steps hold a few updates and the states
        # still agree to rounding: a forward pass of three layers of <= 512 terms rounds
        # by about 3 * sqrt(512) * u = 4e-6 (u = 6e-8): 1e-5 (measured: 3.9e-7). The
        # feedback, schedule and counts are compared exactly. All of it on the first t*
        # steps of both runs.
        torch.testing.assert_close(actions[r, :25], want_actions[:25], atol=1e-5, rtol=0)
        torch.testing.assert_close(actions[r, :t_star], want_actions, atol=5e-3, rtol=0)
        assert {k: int(v[r]) for k, v in snapshot["counts"].items()} == plain.updater.counts
        got_losses = mean_losses(vec_losses[:t_star], r)
        for k, v in mean_losses(losses).items():
            assert math.isclose(got_losses[k], v, rel_tol=1e-4), k
        for k, v in plain.policy.state_dict().items():
            torch.testing.assert_close(snapshot["policy"][r][k], v, atol=1e-3, rtol=0)
        if method == "bd_coach":
            for k, v in plain.human_model.state_dict().items():
                torch.testing.assert_close(snapshot["human_model"][r][k], v, atol=1e-3, rtol=0)
        assert feedback[r, :t_star].abs().sum() > 0 and plain.updater.counts["single"] > 0
    print("t* per seed:", dict(zip(seeds, decided)))


def test_num_seeds_is_validated():
    with pytest.raises(ValueError, match="num_seeds=0"):
        validate_config(config("num_seeds=0"))


def train_seeds(run_dir, *overrides, check=True):
    env = {**os.environ, "WANDB_MODE": "offline"}
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        f"hydra.run.dir={run_dir}",
        "progress=false",
        *overrides,
    ]
    proc = forked.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def eval_steps(run_dir):
    """``(step, seed)`` of every evaluation in the seeds' logs (the one-table view)."""
    return [(int(row["step"]), row["seed"]) for row in evaluations(find_runs([run_dir]))]


def log_lines(run_dir):
    return {p: len(p.read_text().splitlines()) for p in run_dir.rglob("logs/scalars/**/*.csv")}


def test_recipe_with_several_seeds_and_resume(tmp_path):
    train_seeds(
        tmp_path,
        "num_seeds=2",
        "seed=3",
        "total_steps=300",
        "eval_interval=150",
        "eval_episodes=1",
        "env.max_episode_steps=100",
    )
    assert eval_steps(tmp_path) == [(150, 3), (150, 4), (300, 3), (300, 4)]
    agg = read_scalars(tmp_path, prefix=AGGREGATE_PREFIX)  # the run folder's own logs
    assert list(agg) == [150, 300]
    evals = {seed: read_scalars(tmp_path / f"seed_{seed}", prefix="eval/") for seed in (3, 4)}
    for step, a in agg.items():
        per_seed = [evals[seed][step]["success_rate"] for seed in (3, 4)]
        assert a["num_seeds"] == 2
        assert math.isclose(a["success_rate_mean"], sum(per_seed) / 2)
        assert math.isclose(a["success_rate_std"], float(torch.tensor(per_seed).std()))
    # the seeds are the runs; the folder's own logs hold only their aggregate
    assert find_runs([tmp_path]) == [tmp_path / "seed_3", tmp_path / "seed_4"]
    for seed in (3, 4):
        assert list(evals[seed]) == [150, 300]  # the single-run layout
        assert 0 < evals[seed][300]["cumulative_corrections"] <= 300
        policy, human_model, meta = load_policy(tmp_path / f"seed_{seed}")
        assert meta["method"] == "bd_coach" and human_model is not None
    before, _ = load_checkpoint(tmp_path / "checkpoint.pt")
    assert before["step"] == 300

    # Resume: rows written after the last checkpoint (by a run that died) are made again,
    # and read back as the single run's logs are (the last value of a step).
    stale = 7.0  # no success rate
    for name in (
        "seed_3/logs/scalars/eval/success_rate",
        "logs/scalars/aggregate/success_rate_mean",
    ):
        with (tmp_path / f"{name}.csv").open("a") as f:
            f.write(f"450,{stale}\n")
    # and an episode the dead run ended past the checkpoint: the resumed run's envs start
    # new episodes, so no later row would supersede it
    index_csv = tmp_path / "seed_3/logs/scalars/episode/index.csv"
    with index_csv.open("a") as f:
        f.write("301,99.0\n")
    train_seeds(tmp_path / "hydra", f"resume={tmp_path}", "total_steps=450")
    indices = [float(line.split(",")[1]) for line in index_csv.read_text().splitlines()]
    assert 99.0 not in indices and indices == sorted(set(indices))  # each episode once
    assert eval_steps(tmp_path) == [(150, 3), (150, 4), (300, 3), (300, 4), (450, 3), (450, 4)]
    agg = read_scalars(tmp_path, prefix=AGGREGATE_PREFIX)
    assert list(agg) == [150, 300, 450]
    per_seed = [read_scalars(tmp_path / f"seed_{s}", "eval/")[450]["success_rate"] for s in (3, 4)]
    assert stale not in per_seed and agg[450]["success_rate_mean"] == sum(per_seed) / 2
    after, _ = load_checkpoint(tmp_path / "checkpoint.pt")
    assert after["step"] == 450 and after["updater"]["t"] == 450
    # Counters go on from the checkpoint: step 300's corrections plus those of 150 more steps.
    grew = after["updater"]["counts"]["corrections"] - before["updater"]["counts"]["corrections"]
    assert bool((grew > 0).all()) and bool((grew <= 150).all())
    assert after["teacher"]["t"] == 450  # one draw per step for the batch of runs

    # A checkpoint of other seeds is refused, and nothing is written over it.
    config = (tmp_path / "config.yaml").read_text().replace("seed: 3", "seed: 5")
    (tmp_path / "config.yaml").write_text(config)
    lines = log_lines(tmp_path)
    proc = train_seeds(tmp_path / "hydra2", f"resume={tmp_path}", "total_steps=600", check=False)
    assert proc.returncode != 0 and "refusing" in proc.stderr
    assert load_checkpoint(tmp_path / "checkpoint.pt")[0]["step"] == 450
    assert log_lines(tmp_path) == lines

    # A finished run is refused before its logs are touched (the rows past its last
    # checkpoint too: a refused command changes nothing).
    (tmp_path / "config.yaml").write_text(config.replace("seed: 5", "seed: 3"))
    with index_csv.open("a") as f:
        f.write("451,99.0\n")
    lines = log_lines(tmp_path)
    proc = train_seeds(tmp_path / "hydra3", f"resume={tmp_path}", "total_steps=450", check=False)
    assert proc.returncode != 0 and "already holds 450" in proc.stderr
    assert log_lines(tmp_path) == lines
