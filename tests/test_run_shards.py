"""Shards of the stacked runs, their batch updates in threads: the same bits as one thread."""

from __future__ import annotations

import threading

import pytest
import torch
from tensordict import TensorDict

from torchrl_coach import make_human_model, make_policy
from torchrl_coach.trainers.masked_adam import MaskedAdam
from torchrl_coach.trainers.run_shards import ShardThreads, split_runs
from torchrl_coach.trainers.vectorized import StackedCorrectionBuffer, VectorizedCoachUpdater

RUNS, OBS, ACT = 5, 9, 4


def test_split_runs_makes_contiguous_shards_of_every_run():
    assert [(s.first, s.stop) for s in split_runs(16, 2)] == [(0, 8), (8, 16)]
    assert [(s.first, s.stop) for s in split_runs(5, 3)] == [(0, 2), (2, 4), (4, 5)]
    assert [(s.first, s.stop) for s in split_runs(2, 4)] == [(0, 1), (1, 2)]  # one run each
    shard = split_runs(5, 2)[1]
    assert shard.local(torch.tensor([3, 4])).tolist() == [0, 1]
    assert shard.holds(torch.arange(5)).tolist() == [False, False, False, True, True]
    with pytest.raises(ValueError, match="shards must be >= 1"):
        split_runs(4, 0)


def test_shard_params_are_views_of_the_stack():
    updater = make_updater("bd_coach", update_threads=2)
    shard = updater._shards[1]
    views = shard.params(updater.human_model_net)
    views[0].add_(1.0)  # lands in the stacked tensor, runs 3 and 4 only
    stacked = updater.human_model_net.params[0]
    assert torch.equal(stacked[3:], views[0])
    assert all(
        v.data_ptr() == p[3].data_ptr() for v, p in zip(views, updater.human_model_net.params)
    )


def test_masked_adam_steps_a_shards_rows_as_the_stack():
    torch.manual_seed(0)
    grads = [torch.randn(6, 3, 2), torch.randn(6, 2)]
    stacked = [torch.randn(6, 3, 2), torch.randn(6, 2)]
    sharded = [p.clone() for p in stacked]
    whole, parts = MaskedAdam(stacked, lr=0.1), MaskedAdam(sharded, lr=0.1)
    runs = torch.tensor([1, 4, 5])
    whole.step(runs, grads, stacked=True)
    # the rows of runs 4 .. 5 (a shard from run 4), and runs 1 .. 3 on theirs
    parts.step(torch.tensor([4, 5]), [g[4:] for g in grads], stacked=True, first=4)
    parts.step(torch.tensor([1]), [g[1:4] for g in grads], stacked=True, first=1)
    assert all(map(torch.equal, stacked, sharded))
    assert torch.equal(whole.steps, parts.steps)


def test_shard_threads_run_every_job_and_raise_a_jobs_error():
    threads = ShardThreads(3)
    seen: list[tuple[int, str]] = []

    def job(k: int) -> None:
        seen.append((k, threading.current_thread().name))

    before = threading.active_count()
    threads.map(job, [(0,)])  # one job: this thread, no pool
    assert threading.active_count() == before
    threads.map(job, [(1,), (2,), (3,)])
    assert sorted(k for k, _ in seen) == [0, 1, 2, 3]
    assert dict(seen)[1] == threading.current_thread().name  # the first job runs here
    assert all(name.startswith("run-shard") for k, name in seen if k > 1)

    def failing(k: int) -> None:
        if k == 2:
            raise RuntimeError("job 2 failed")
        seen.append((k, "after"))

    with pytest.raises(RuntimeError, match="job 2 failed"):
        threads.map(failing, [(1,), (2,), (3,)])
    assert (1, "after") in seen and (3, "after") in seen  # the others still ran
    with pytest.raises(ValueError, match="4 jobs for 3 threads"):
        threads.map(job, [(k,) for k in range(4)])
    threads.close()
    assert threading.active_count() == before


def make_updater(method: str, update_threads: int) -> VectorizedCoachUpdater:
    torch.manual_seed(0)
    policies = [make_policy(OBS, ACT) for _ in range(RUNS)]
    human_models = [make_human_model(OBS, ACT) for _ in range(RUNS)]
    generators = [torch.Generator().manual_seed(s) for s in range(RUNS)]
    return VectorizedCoachUpdater(
        method,
        policies=policies,
        human_models=human_models if method == "bd_coach" else None,
        buffer=StackedCorrectionBuffer(RUNS, 60, batch_size=8, generators=generators),
        error_magnitude=0.1,
        buffer_sampling_rate=3,
        update_threads=update_threads,
    )


def flat_state(state: object) -> list[torch.Tensor]:
    """Every tensor and number of a state dict, in order (strings are names, not state)."""
    if isinstance(state, str):
        return []
    if isinstance(state, torch.Tensor):
        return [state]
    if isinstance(state, dict):
        return [t for v in state.values() for t in flat_state(v)]
    if isinstance(state, list | tuple):
        return [t for v in state for t in flat_state(v)]
    return [torch.as_tensor(state)]


@pytest.mark.parametrize("method", ["bd_coach", "d_coach"])
def test_sharded_updates_are_the_one_thread_updates_bit_for_bit(method):
    # 1 thread, 2 shards (3 + 2 runs) and one shard per run; at each step a random
    # subset of the runs is corrected, so shards update alone, together or not at all
    updaters = [make_updater(method, t) for t in (1, 2, RUNS)]
    assert [u.update_threads for u in updaters] == [1, 2, RUNS]
    generator = torch.Generator().manual_seed(1)
    losses: list[list[dict]] = [[] for _ in updaters]
    for t in range(120):
        corrected = torch.rand(RUNS, 1, generator=generator) < 0.5
        step = TensorDict(
            observation=torch.randn(RUNS, OBS, generator=generator),
            action=torch.rand(RUNS, ACT, generator=generator) * 2 - 1,
            batch_size=[RUNS],
        )
        step["next", "feedback"] = torch.randint(-1, 2, (RUNS, ACT), generator=generator).float()
        step["next", "feedback"] *= corrected
        infos = [u.step(step.clone()) for u in updaters]
        for info in infos[1:]:
            assert all(torch.equal(info[k], infos[0][k]) for k in info)
        if t % 10 == 9:
            for record, u in zip(losses, updaters):
                record.append(u.pop_losses())
    assert int(updaters[0].counts["policy_batch"].sum()) > 100  # batch updates were made
    want = flat_state(updaters[0].state_dict())
    for u, record in zip(updaters[1:], losses[1:]):
        assert all(map(torch.equal, want, flat_state(u.state_dict())))
        for got, expected in zip(record, losses[0]):
            assert got.keys() == expected.keys()
            # NaN: no such update in those steps
            assert all(torch.equal(got[k].nan_to_num(-1), expected[k].nan_to_num(-1)) for k in got)
    for u in updaters:
        u.close()


def test_update_threads_is_checked_and_falls_back_where_there_is_no_closed_form():
    with pytest.raises(ValueError, match="update_threads must be an integer >= 1"):
        make_updater("bd_coach", update_threads=0)
    torch.manual_seed(0)
    updater = VectorizedCoachUpdater(
        "d_coach",
        policies=[make_policy(OBS, ACT) for _ in range(RUNS)],
        buffer=StackedCorrectionBuffer(RUNS, 60, batch_size=8),
        error_magnitude=0.1,
        closed_form=False,  # autograd's gradients: the whole stack, in this thread
        update_threads=2,
    )
    assert updater.update_threads == 1
