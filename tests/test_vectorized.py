"""N independent runs in one process (torchrl_coach.vectorized) against the single run."""

import copy
import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from torchrl_coach import CoachUpdater, make_correction_buffer, make_human_model, make_policy
from torchrl_coach.checkpoint import load_checkpoint
from torchrl_coach.experiment import build_run, load_policy, make_collector, validate_config
from torchrl_coach.human_model_loss import human_model_loss
from torchrl_coach.masked_adam import MaskedAdam
from torchrl_coach.tracking import read_scalars
from torchrl_coach.vectorized import (
    StackedCorrectionBuffer,
    StackedMLP,
    VectorizedCoachUpdater,
    build_vectorized_run,
    sampling_generator,
)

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


def updaters(method, b=3, batch_size=5):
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


@pytest.mark.parametrize("method", ["bd_coach", "d_coach", "coach"])
def test_each_run_is_the_single_run(method, float64):
    plain, vec, rng = updaters(method)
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
def plain_trace(cfg, steps):
    run = build_run(cfg)
    collector = make_collector(run, steps)
    actions, feedback = [], []
    for data in collector:
        run.updater.step(data)
        actions.append(data["action"].reshape(-1).clone())
        feedback.append(data["next", "feedback"].reshape(-1).clone())
    collector.shutdown()
    return torch.stack(actions), torch.stack(feedback), run


def vectorized_trace(cfg, steps):
    run = build_vectorized_run(cfg)
    td = run.env.reset()
    actions, feedback = [], []
    for _ in range(steps):
        td = run.updater.policy(td)
        data, td = run.env.step_and_maybe_reset(td)
        run.updater.step(data)
        actions.append(data["action"].clone())
        feedback.append(data["next", "feedback"].clone())
    run.close()
    return torch.stack(actions, 1), torch.stack(feedback, 1), run


@pytest.mark.parametrize(
    "num_seeds, method, steps",
    [(1, "bd_coach", 200), (4, "bd_coach", 300), (4, "d_coach", 300), (4, "coach", 300)],
)
def test_seeds_match_their_plain_runs(num_seeds, method, steps):
    # max_episode_steps=100: several episodes, ending at different steps in different seeds
    common = [f"method={method}", "env.max_episode_steps=100", "seed=7"]
    actions, feedback, vec = vectorized_trace(config(*common, f"num_seeds={num_seeds}"), steps)
    vec_losses = vec.updater.pop_losses()
    for r, seed in enumerate(vec.seeds):
        want_actions, want_feedback, plain = plain_trace(
            config(*common[:-1], f"seed={seed}"), steps
        )
        assert torch.equal(feedback[r], want_feedback)  # the teacher saw the same steps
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
        # feedback, schedule and counts are compared exactly.
        torch.testing.assert_close(actions[r, :25], want_actions[:25], atol=1e-5, rtol=0)
        torch.testing.assert_close(actions[r], want_actions, atol=5e-3, rtol=0)
        assert {k: int(v[r]) for k, v in vec.updater.counts.items()} == plain.updater.counts
        for k, v in plain.updater.pop_losses().items():
            assert math.isclose(float(vec_losses[k][r]), v, rel_tol=1e-4), k
        for k, v in plain.policy.state_dict().items():
            torch.testing.assert_close(
                vec.updater.policy_net.state_dict(r)[k], v, atol=1e-3, rtol=0
            )
        if method == "bd_coach":
            for k, v in plain.human_model.state_dict().items():
                torch.testing.assert_close(
                    vec.updater.human_model_net.state_dict(r)[k], v, atol=1e-3, rtol=0
                )
    assert feedback.abs().sum() > 0 and vec.updater.counts["single"].min() > 0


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
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def summary_steps(run_dir):
    with (run_dir / "summary.csv").open() as f:
        return [(int(r["step"]), int(r["seed"])) for r in csv.DictReader(f)]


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
    with (tmp_path / "summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert summary_steps(tmp_path) == [(150, 3), (150, 4), (300, 3), (300, 4)]
    with (tmp_path / "aggregate.csv").open() as f:
        agg = list(csv.DictReader(f))
    assert [int(r["step"]) for r in agg] == [150, 300]
    for a in agg:
        per_seed = [float(r["success_rate"]) for r in rows if r["step"] == a["step"]]
        assert math.isclose(float(a["success_rate_mean"]), sum(per_seed) / 2)
        assert math.isclose(float(a["success_rate_std"]), float(torch.tensor(per_seed).std()))
    for seed in (3, 4):
        evals = read_scalars(tmp_path / f"seed_{seed}", prefix="eval/")  # the single-run layout
        assert list(evals) == [150, 300]
        assert 0 < evals[300]["cumulative_corrections"] <= 300
        policy, human_model, meta = load_policy(tmp_path / f"seed_{seed}")
        assert meta["method"] == "bd_coach" and human_model is not None
    before, _ = load_checkpoint(tmp_path / "checkpoint.pt")
    assert before["step"] == 300

    # Resume: a row written after the last checkpoint (by a run that died) is made again.
    with (tmp_path / "summary.csv").open("a") as f:
        f.write("450,3" + ",0" * 14 + "\n")
    train_seeds(tmp_path / "hydra", f"resume={tmp_path}", "total_steps=450")
    assert summary_steps(tmp_path) == [(150, 3), (150, 4), (300, 3), (300, 4), (450, 3), (450, 4)]
    after, _ = load_checkpoint(tmp_path / "checkpoint.pt")
    assert after["step"] == 450 and after["updater"]["t"] == 450
    # Counters go on from the checkpoint: step 300's corrections plus those of 150 more steps.
    grew = after["updater"]["counts"]["corrections"] - before["updater"]["counts"]["corrections"]
    assert bool((grew > 0).all()) and bool((grew <= 150).all())
    assert after["teacher"]["t"] == 450  # one draw per step for the batch of runs

    # A checkpoint of other seeds is refused, and nothing is written over it.
    config = (tmp_path / "config.yaml").read_text().replace("seed: 3", "seed: 5")
    (tmp_path / "config.yaml").write_text(config)
    proc = train_seeds(tmp_path / "hydra2", f"resume={tmp_path}", "total_steps=600", check=False)
    assert proc.returncode != 0 and "refusing" in proc.stderr
    assert load_checkpoint(tmp_path / "checkpoint.pt")[0]["step"] == 450
    assert len(summary_steps(tmp_path)) == 6
