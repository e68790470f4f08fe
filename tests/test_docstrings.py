"""The examples in the docstrings of the public pieces run as written."""

import doctest
import importlib

import pytest

MODULES = [
    "torchrl_coach._loss_base",
    "torchrl_coach.adam_step",
    "torchrl_coach.buffer",
    "torchrl_coach.corrective_loss",
    "torchrl_coach.human_model_loss",
    "torchrl_coach.masked_adam",
    "torchrl_coach.teacher_transform",
    "torchrl_coach.teachers",
    "torchrl_coach.updater",
    "torchrl_coach.vectorized",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no docstring example"
    assert result.failed == 0
