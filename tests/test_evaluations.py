"""Evaluations in a child process: the results of the training's own, logged in step order."""

from __future__ import annotations

from functools import partial

import pytest
import torch
from children import child_outlives_killed_parent

from torchrl_coach.envs import make_env
from torchrl_coach.modules.models import make_policy
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.evaluations import Evaluations, EvaluationWorker, make_all
from torchrl_coach.runs.experiment import evaluate, evaluate_stacked

ENV = partial(make_env, "plate-slide", seed=7, max_episode_steps=40)


def policy_at(version: int):
    torch.manual_seed(version)
    return make_policy(6, 4, num_cells=[256, 128])


@pytest.mark.parametrize("start_method", ["fork", "spawn"])
def test_the_worker_evaluates_as_the_training_process_would(start_method):
    # Three evaluations of changing parameters on one eval env, here and in the child: the
    # same episodes (the env's own stream goes on across evaluations in both). The parameters
    # change here while the child evaluates: its policy must be a copy, also when spawned.
    policy, env = policy_at(0), ENV()
    worker = EvaluationWorker(ENV, policy, episodes=2, start_method=start_method)
    try:
        expected = []
        for version in range(3):
            policy.load_state_dict(policy_at(version).state_dict())
            worker.submit(policy)
            expected.append(evaluate(policy, env, 2))
        assert worker.pending == 3
        results = [worker.result() for _ in range(3)]
    finally:
        worker.close()
    assert results == expected
    assert len({r["return"] for r in results}) == 3  # three policies, three sets of episodes
    assert not worker.process.is_alive()


def test_a_worker_that_cannot_make_its_env_says_so():
    def broken():
        raise ValueError("no such task")

    with pytest.raises(RuntimeError, match="no such task"):
        EvaluationWorker(broken, policy_at(0), episodes=1, start_method="fork")


def test_a_failed_evaluation_is_reported_and_the_worker_goes_on():
    policy = policy_at(0)
    worker = EvaluationWorker(ENV, policy, episodes=1, start_method="fork")
    try:
        wrong = make_policy(6, 4, num_cells=[8])  # another architecture: its state does not fit
        worker.submit(wrong)
        with pytest.raises(RuntimeError, match="failed evaluating"):
            worker.result()
        worker.submit(policy)
        assert worker.result() == evaluate(policy, ENV(), 1)
    finally:
        worker.close()


def test_the_worker_evaluates_stacked_runs_as_the_many_seeds_loop_would():
    # evaluate_stacked of three runs on their three eval envs, here and in the child
    from torchrl_coach.modules.stacked import StackedMLP, StackedPolicy

    factories = [partial(make_env, "plate-slide", seed=s, max_episode_steps=30) for s in (1, 2, 3)]
    policy = StackedPolicy(StackedMLP([policy_at(v) for v in range(3)]))
    worker = EvaluationWorker(
        partial(make_all, factories), policy, episodes=1, evaluate_fn=evaluate_stacked
    )
    try:
        envs = make_all(factories)
        expected = []
        for _ in range(2):
            worker.submit(policy)
            expected.append(evaluate_stacked(policy, envs, 1))
            for p in policy.net.params:  # the parameters move on while the child evaluates
                p.add_(0.05)
        results = [worker.result() for _ in range(2)]
    finally:
        worker.close()
    assert results == expected and results[0] != results[1]


_KEPT: list = []  # the worker of the process the test kills, kept (not closed) until then


def _start_worker() -> int:
    _KEPT.append(EvaluationWorker(ENV, policy_at(0), episodes=1, start_method="fork"))
    return _KEPT[-1].process.pid


def test_the_worker_ends_when_the_training_process_is_killed():
    # A forked child holds a copy of its parent's end of the pipe (no end of file when the
    # parent dies): it must notice the parent is gone and end, not wait forever.
    assert not child_outlives_killed_parent(_start_worker)


class HeldWorker:
    """An EvaluationWorker whose results arrive when the test says."""

    def __init__(self) -> None:
        self.results: list[dict] = []
        self.pending = 0
        self.released = 0

    def submit(self, policy) -> None:
        self.results.append({"success_rate": float(len(self.results))})
        self.pending += 1

    def ready(self) -> bool:
        return self.released > len(self.results) - self.pending

    def result(self) -> dict:
        self.pending -= 1
        return self.results[len(self.results) - self.pending - 1]

    def close(self) -> None:
        pass


def test_logs_wait_for_the_evaluation_before_them_and_checkpoints_for_its_results(tmp_path):
    logged, worker = [], HeldWorker()
    path = tmp_path / "checkpoint.pt"
    evaluations = Evaluations(policy_at(0), None, 1, worker=worker, checkpoint_path=path)

    def row(step):
        return partial(logged.append, step)

    def evaluation(step):
        return lambda results: logged.append((step, results["success_rate"]))

    evaluations.later(row(90))  # nothing out: logged at once
    assert logged == [90]
    state = b"the state of step 100"
    evaluations.evaluate(evaluation(100), state)
    evaluations.later(row(130))
    evaluations.evaluate(evaluation(200), b"the state of step 200")
    evaluations.later(row(210))
    evaluations.poll()
    assert logged == [90] and not path.exists()

    worker.released = 1  # the first evaluation is in: its row, its checkpoint, the row after
    evaluations.poll()
    assert logged == [90, (100, 0.0), 130]
    assert path.read_bytes() == state

    evaluations.later(row(220))  # still behind the second evaluation
    evaluations.finish()  # waits for it
    assert logged == [90, (100, 0.0), 130, (200, 1.0), 210, 220]
    assert path.read_bytes() == b"the state of step 200"


def test_without_a_worker_each_evaluation_is_made_and_logged_at_once(tmp_path):
    logged, policy = [], policy_at(1)
    path = tmp_path / "c.pt"
    evaluations = Evaluations(policy, ENV(), 1, checkpoint_path=path)
    evaluations.evaluate(logged.append)
    assert logged == [evaluate(policy, ENV(), 1)] and not path.exists()  # no state given
    evaluations.evaluate(logged.append, b"state")
    assert len(logged) == 2 and path.read_bytes() == b"state"


def test_a_stopped_run_logs_its_evaluations_out_and_leaves_their_checkpoint(tmp_path):
    # The recipe's way: the state bytes of the evaluation's step, written after its row.
    from torchrl_coach.runs.checkpoint import checkpoint_bytes

    logged, worker = [], HeldWorker()
    path = tmp_path / "checkpoint.pt"
    evaluations = Evaluations(policy_at(0), None, 1, worker=worker, checkpoint_path=path)
    state = checkpoint_bytes({"counters": {"step": 100}}, {"task": "plate-slide"})
    evaluations.evaluate(logged.append, state)
    evaluations.close()  # a stopped run: its evaluations first
    payload, meta = load_checkpoint(path)
    assert payload["counters"] == {"step": 100} and meta == {"task": "plate-slide"}
    assert logged == [{"success_rate": 0.0}]
