"""Experiments: building a run from its config, evaluating, checkpoints, logs, grids, results."""
