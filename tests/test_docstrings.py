"""The examples in the docstrings of the public pieces run as written."""

import doctest
import importlib

import pytest

MODULES = [
    "torchrl_coach.collectors.overlapped",
    "torchrl_coach.objectives.common",
    "torchrl_coach.trainers.adam_step",
    "torchrl_coach.data.buffer",
    "torchrl_coach.envs.metaworld_batch",
    "torchrl_coach.objectives.corrective",
    "torchrl_coach.objectives.human_model",
    "torchrl_coach.trainers.masked_adam",
    "torchrl_coach.trainers.mlp_gradients",
    "torchrl_coach.envs.transforms.teacher",
    "torchrl_coach.teachers.simulated",
    "torchrl_coach.trainers.updater",
    "torchrl_coach.trainers.vectorized",
    "torchrl_coach.trainers.vectorized_hg_dagger",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no docstring example"
    assert result.failed == 0
