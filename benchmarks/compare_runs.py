"""Checks that two run folders hold the same results: CSV logs and saved tensors.

A change that must not alter training (a refactoring, a faster path) is checked
by running the same command before and after it and comparing the two folders:

    python recipes/train.py total_steps=3000 progress=false hydra.run.dir=/tmp/before
    ...  # the change
    python recipes/train.py total_steps=3000 progress=false hydra.run.dir=/tmp/after
    python benchmarks/compare_runs.py /tmp/before /tmp/after

Every ``*.csv`` under the folders (TorchRL's CSV logs, the many-seeds tables) is
compared cell by cell, except wall-clock columns and files; every ``*.pt``
(``models.pt``, ``checkpoint.pt``) is loaded with ``weights_only=True`` and
compared tensor by tensor with ``torch.equal``. ``--atol`` compares the
numbers within a tolerance instead, for a change that reorders floating-point
sums. Exits with status 1 and names each difference when anything differs.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

# Columns and files that measure the machine, not the training.
WALL_TIME = ("wall_time",)


def _is_wall_time(name: str) -> bool:
    return any(w in name for w in WALL_TIME)


def _leaves(value: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(path, leaf)`` for every leaf of nested dicts, lists and tuples."""
    if isinstance(value, dict) and isinstance(value.get("_len"), int):
        # A TorchRL storage's state: the rows past its length were never written
        # (allocated with torch.empty), so only the first ``_len`` rows are results.
        n = value["_len"]
        value = {
            k: (
                {name: t[:n] for name, t in v.items()}
                if k == "_storage" and isinstance(v, dict)
                else v
            )
            for k, v in value.items()
        }
    if isinstance(value, dict):
        for key in sorted(value, key=str):
            yield from _leaves(value[key], f"{prefix}/{key}")
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _leaves(item, f"{prefix}[{i}]")
    else:
        yield prefix, value


def _same_number(a: str, b: str, atol: float) -> bool:
    try:
        x, y = float(a), float(b)
    except ValueError:
        return a == b
    if math.isnan(x) or math.isnan(y):
        return math.isnan(x) and math.isnan(y)
    return x == y if atol == 0 else abs(x - y) <= atol


def compare_csv(a: Path, b: Path, atol: float) -> list[str]:
    with a.open(newline="") as f:
        rows_a = list(csv.reader(f))
    with b.open(newline="") as f:
        rows_b = list(csv.reader(f))
    if len(rows_a) != len(rows_b):
        return [f"{a.name}: {len(rows_a)} rows against {len(rows_b)}"]
    header = rows_a[0] if rows_a else []
    problems = []
    for i, (row_a, row_b) in enumerate(zip(rows_a, rows_b)):
        if len(row_a) != len(row_b):
            problems.append(f"row {i}: {len(row_a)} cells against {len(row_b)}")
            continue
        for j, (x, y) in enumerate(zip(row_a, row_b)):
            column = header[j] if j < len(header) else str(j)
            if not _is_wall_time(column) and not _same_number(x, y, atol):
                problems.append(f"row {i}, {column}: {x} against {y}")
    return problems


def compare_tensors(a: Path, b: Path, atol: float) -> list[str]:
    leaves_a = dict(_leaves(torch.load(a, map_location="cpu", weights_only=True)))
    leaves_b = dict(_leaves(torch.load(b, map_location="cpu", weights_only=True)))
    problems = [f"{k}: only in the first" for k in leaves_a.keys() - leaves_b.keys()]
    problems += [f"{k}: only in the second" for k in leaves_b.keys() - leaves_a.keys()]
    for key in sorted(leaves_a.keys() & leaves_b.keys()):
        x, y = leaves_a[key], leaves_b[key]
        if _is_wall_time(key):
            continue
        if isinstance(x, torch.Tensor) and isinstance(y, torch.Tensor):
            if x.shape != y.shape or x.dtype != y.dtype:
                problems.append(
                    f"{key}: {x.dtype}{tuple(x.shape)} against {y.dtype}{tuple(y.shape)}"
                )
            elif atol == 0 or not x.is_floating_point():
                if not torch.equal(x, y):
                    problems.append(f"{key}: tensors differ")
            elif not torch.allclose(x, y, atol=atol, rtol=0, equal_nan=True):
                problems.append(f"{key}: max difference {float((x - y).abs().max()):.3g}")
        elif x != y and not (x != x and y != y):  # NaN equals NaN here
            problems.append(f"{key}: {x!r} against {y!r}")
    return problems


def compare_runs(first: Path, second: Path, atol: float = 0.0) -> dict[str, list[str]]:
    """Differences per file (relative path); empty where the two folders agree."""
    found: dict[str, list[str]] = {}
    names_a = {p.relative_to(first) for p in first.rglob("*") if p.suffix in (".csv", ".pt")}
    names_b = {p.relative_to(second) for p in second.rglob("*") if p.suffix in (".csv", ".pt")}
    for name in sorted(names_a ^ names_b):
        found[str(name)] = ["present in one folder only"]
    for name in sorted(names_a & names_b):
        if _is_wall_time(name.stem):
            continue
        compare = compare_csv if name.suffix == ".csv" else compare_tensors
        problems = compare(first / name, second / name, atol)
        found[str(name)] = problems
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("first", type=Path)
    parser.add_argument("second", type=Path)
    parser.add_argument("--atol", type=float, default=0.0, help="0: exact (the default)")
    args = parser.parse_args()
    found = compare_runs(args.first, args.second, args.atol)
    differing = {name: problems for name, problems in found.items() if problems}
    for name, problems in differing.items():
        print(f"{name}:")
        for problem in problems[:10]:
            print(f"    {problem}")
        if len(problems) > 10:
            print(f"    ... {len(problems) - 10} more")
    how = "exactly" if args.atol == 0 else f"within {args.atol}"
    print(f"{len(found) - len(differing)} of {len(found)} files agree {how}.")
    sys.exit(1 if differing else 0)


if __name__ == "__main__":
    main()
