"""Evaluations in a child process: the results of the training's own, logged in step order."""

from __future__ import annotations

import math
from functools import partial

import pytest
import torch

from torchrl_coach.envs import make_env
from torchrl_coach.modules.models import make_policy
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.evaluations import Evaluations, EvaluationWorker
from torchrl_coach.runs.experiment import evaluate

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


class Recorder:
    """A logger's log_metrics, recorded."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, dict]] = []

    def log_metrics(self, metrics, step=None):
        self.rows.append((step, dict(metrics)))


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


def test_rows_wait_for_the_evaluation_before_them_and_checkpoints_for_their_row(tmp_path):
    recorder, worker = Recorder(), HeldWorker()
    path = tmp_path / "checkpoint.pt"
    evaluations = Evaluations(
        [recorder], policy_at(0), None, 1, worker=worker, checkpoint_path=path
    )
    evaluations.log({"episode/length": 3.0}, 90)  # nothing out: logged at once
    assert [s for s, _ in recorder.rows] == [90]
    state = b"the state of step 100"
    evaluations.evaluate(100, {"eval/step": 100.0}, state)
    evaluations.log({"episode/length": 4.0}, 130)
    evaluations.evaluate(200, {"eval/step": 200.0}, b"the state of step 200")
    evaluations.log({"episode/length": 5.0}, 210)
    evaluations.poll()
    assert [s for s, _ in recorder.rows] == [90] and not path.exists()
    assert math.isnan(evaluations.last["success_rate"])

    worker.released = 1  # the first evaluation is in: its row, its checkpoint, the row after
    evaluations.poll()
    assert [s for s, _ in recorder.rows] == [90, 100, 130]
    assert recorder.rows[1][1] == {"eval/step": 100.0, "eval/success_rate": 0.0}
    assert path.read_bytes() == state and evaluations.last == {"success_rate": 0.0}

    evaluations.log({"episode/length": 6.0}, 220)  # still behind the second evaluation
    assert evaluations.finish() == {"success_rate": 1.0}  # waits for it
    assert [s for s, _ in recorder.rows] == [90, 100, 130, 200, 210, 220]
    assert path.read_bytes() == b"the state of step 200"


def test_without_a_worker_each_evaluation_is_made_and_logged_at_its_step(tmp_path):
    recorder, policy, env = Recorder(), policy_at(1), ENV()
    evaluations = Evaluations([recorder], policy, env, 1, checkpoint_path=tmp_path / "c.pt")
    evaluations.evaluate(50, {"eval/step": 50.0})
    expected = evaluate(policy, ENV(), 1)
    assert recorder.rows == [
        (50, {"eval/step": 50.0, **{f"eval/{k}": v for k, v in expected.items()}})
    ]
    assert evaluations.last == expected and not (tmp_path / "c.pt").exists()  # no state given


def test_a_run_with_its_evaluations_out_leaves_a_checkpoint_with_its_row(tmp_path):
    # The recipe's way: the state bytes of the evaluation's step, written after its row.
    from torchrl_coach.runs.checkpoint import checkpoint_bytes

    recorder, worker = Recorder(), HeldWorker()
    path = tmp_path / "checkpoint.pt"
    evaluations = Evaluations(
        [recorder], policy_at(0), None, 1, worker=worker, checkpoint_path=path
    )
    state = checkpoint_bytes({"counters": {"step": 100}}, {"task": "plate-slide"})
    evaluations.evaluate(100, {}, state)
    evaluations.close()  # a stopped run: its evaluations first
    payload, meta = load_checkpoint(path)
    assert payload["counters"] == {"step": 100} and meta == {"task": "plate-slide"}
    assert [s for s, _ in recorder.rows] == [100]
