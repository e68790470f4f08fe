"""recipes/grid_tables.py: the docs' grid tables are made from the published CSVs."""

import shutil
import sys
from pathlib import Path

import forked
import pytest

ROOT = Path(__file__).resolve().parents[1]
GRID = ROOT / "results" / "grid"
sys.path.insert(0, str(ROOT / "recipes"))
from grid_tables import tables  # noqa: E402

PUBLISHED = tables(GRID)


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_every_table_is_in_the_docs_as_published(name):
    # A table edited by hand, or a cell published without regenerating the docs, fails here.
    doc = ROOT / ("README.md" if name == "summary" else "docs/results.md")
    assert PUBLISHED[name] in doc.read_text(), (
        f"{doc.name} lacks the table '{name}': run python recipes/grid_tables.py results/grid"
    )


def test_a_cell_not_published_reads_not_run_yet(tmp_path):
    grid = tmp_path / "grid"
    shutil.copytree(GRID / "fig5_1", grid / "fig5_1", ignore=shutil.ignore_patterns("*.p*"))
    shutil.copy(GRID / "fig5_3_best.csv", grid)
    cell = grid / "fig5_1" / "drawer-open" / "d_coach" / "e0.01_K15000_relative_raw_seed0_n20"
    for suffix in ("_final.csv", ".csv"):
        Path(str(cell) + suffix).unlink()
    text = tables(grid, "cells", "fig5_1")["cells fig5_1"]
    row = next(line for line in text.splitlines() if line.startswith("| drawer-open | D-COACH"))
    assert row.split(" | ")[2] == "not run yet"
    assert text.count("not run yet") == 1
    assert "**0.999**; 1.00 ± 0.00; 19356 ± 263" in row  # its neighbours still read


def test_wrong_folder_is_one_line_not_a_traceback(tmp_path):
    out = forked.run(
        [sys.executable, str(ROOT / "recipes" / "grid_tables.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,  # bounds a hang; start-up is slow on a busy machine
    )
    assert out.returncode == 2
    assert "fig5_3_best.csv not found" in out.stderr
    assert "Traceback" not in out.stderr
