"""Figure 5.3's choice of each method's best (e, K) from published cells of Figures 5.1 and 5.2."""

import csv
import sys
from pathlib import Path

import torch

from torchrl_coach.runs.best_setting import (
    CANDIDATES,
    TASKS,
    choose,
    overrides,
    read_cells,
    score_difference,
)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
import best_setting as recipe  # noqa: E402


def publish(root: Path, task: str, method: str, e: float, k: int, successes: list[list[float]],
            corrections: float = 1000.0, condition_tail: str = "relative, raw oracle") -> None:  # fmt: skip
    """A published cell as the grid writes it: ``<cell>_final.csv`` and ``<cell>_seeds.csv``."""
    folder = root / task / method
    folder.mkdir(parents=True, exist_ok=True)
    name = f"e{e}_K{k}_{condition_tail.split(',')[0]}_raw_seed0_n{len(successes)}"
    with (folder / f"{name}_final.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "method", "condition", "seeds"])
        w.writerow([task, method, f"e={e}, K={k}, {condition_tail}", len(successes)])
    with (folder / f"{name}_seeds.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["seed", "step", "success_rate", "cumulative_corrections"])
        for seed, curve in enumerate(successes):
            for i, s in enumerate(curve):
                w.writerow([seed, 2500 * (i + 1), s, corrections * (i + 1) / len(curve)])


def full_grid(root: Path, score: dict[tuple[str, float, int], float]) -> None:
    """Every cell of Figures 5.1 and 5.2 for both methods, 3 seeds, success ``score`` at each eval
    (0.5 unless given), the e = 0.1, K = 15000 cell published under both figures."""
    for method in ("bd_coach", "d_coach"):
        for e, k in CANDIDATES:
            figure = "fig5_2" if k != 15000 else "fig5_1"
            for task in TASKS:
                s = score.get((method, e, k), 0.5)
                publish(root / figure, task, method, e, k, [[s, s]] * 3)
    for task in TASKS:  # fig5_2's copy of the shared cell, other numbers: must not be read
        publish(root / "fig5_2", task, "bd_coach", 0.1, 15000, [[0.0, 0.0]] * 3)


def test_the_highest_mean_success_over_tasks_is_chosen(tmp_path):
    full_grid(tmp_path, {("bd_coach", 0.01, 15000): 0.75, ("d_coach", 0.1, 3000): 0.625})
    cells = read_cells([tmp_path / "fig5_1", tmp_path / "fig5_2"])
    assert len(cells) == 2 * len(CANDIDATES) * len(TASKS)  # the shared cell read once
    bd, d = choose(cells)
    assert bd.complete and d.complete
    assert (bd.best.error_magnitude, bd.best.buffer_size) == (0.01, 15000)
    assert (d.best.error_magnitude, d.best.buffer_size) == (0.1, 3000)
    # fig5_1's shared cell (0.5) was read, not fig5_2's copy (0.0)
    shared = next(c for c in bd.ranked if (c.error_magnitude, c.buffer_size) == (0.1, 15000))
    assert shared.score == 0.5
    assert overrides([bd, d]) == [
        "best.bd_coach.error_magnitude=0.01",
        "best.bd_coach.buffer_size=15000",
        "best.d_coach.error_magnitude=0.1",
        "best.d_coach.buffer_size=3000",
    ]


def test_the_score_averages_tasks_not_seeds(tmp_path):
    # One task with many good seeds must not outweigh two tasks with few: per task first.
    for task, seeds in zip(TASKS, (10, 1, 1)):
        publish(tmp_path, task, "d_coach", 1.0, 15000, [[1.0]] * seeds)
        publish(
            tmp_path, task, "d_coach", 0.1, 15000, [[0.0]] * seeds if task == TASKS[0] else [[1.0]]
        )
    (d,) = choose(read_cells([tmp_path]), methods=("d_coach",))
    scores = {(c.error_magnitude, c.buffer_size): c.score for c in d.ranked}
    assert scores[(1.0, 15000)] == 1.0
    assert abs(scores[(0.1, 15000)] - 2 / 3) < 1e-12  # (0 + 1 + 1) / 3; seed-weighted: 2/12
    assert not d.complete  # three candidates have no cell


def test_a_tie_goes_to_fewer_corrections_and_other_teachers_are_left_out(tmp_path):
    for task in TASKS:
        publish(tmp_path, task, "bd_coach", 0.1, 15000, [[1.0]] * 2, corrections=30000)
        publish(tmp_path, task, "bd_coach", 1.0, 15000, [[1.0]] * 2, corrections=20000)
        # a better cell of another teacher (clipped oracle) and with noise: not candidates
        publish(tmp_path / "clipped", task, "bd_coach", 0.01, 15000, [[1.0]] * 2, 100,
                "relative, clipped oracle")  # fmt: skip
        publish(tmp_path / "noisy", task, "bd_coach", 0.01, 15000, [[1.0]] * 2, 100,
                "relative, raw oracle, noise sign_flip=0.1")  # fmt: skip
    (bd,) = choose(read_cells([tmp_path]), methods=("bd_coach",))
    assert (bd.best.error_magnitude, bd.best.corrections[TASKS[0]]) == (1.0, [20000.0, 20000.0])
    assert [c.error_magnitude for c in bd.ranked if c.success] == [1.0, 0.1]


def test_a_tie_survives_the_order_of_the_sums(tmp_path):
    # The same success rates in another seed order: their float means differ in the last bit
    # (0.1 + 0.2 + 0.3 != 0.3 + 0.2 + 0.1), which must not decide against fewer corrections.
    assert sum([0.1, 0.2, 0.3]) != sum([0.3, 0.2, 0.1])
    for task in TASKS:
        publish(tmp_path, task, "d_coach", 0.1, 15000, [[0.1], [0.2], [0.3]], corrections=30000)
        publish(tmp_path, task, "d_coach", 0.1, 3000, [[0.3], [0.2], [0.1]], corrections=29000)
    (d,) = choose(read_cells([tmp_path]), methods=("d_coach",))
    large, small = (next(c for c in d.ranked if c.buffer_size == k) for k in (15000, 3000))
    assert large.score != small.score  # the rounding the tie has to see through
    assert (d.best.buffer_size, d.best.final_corrections) == (3000, 29000.0)


def test_score_difference_interval(tmp_path):
    for task in TASKS:
        publish(tmp_path, task, "d_coach", 0.1, 15000, [[1.0], [0.5]])
        publish(tmp_path, task, "d_coach", 0.01, 15000, [[0.25], [0.25]])
    (d,) = choose(read_cells([tmp_path]), methods=("d_coach",))
    g = torch.Generator().manual_seed(0)
    point, low, high = score_difference(d.ranked[1], d.best, 2000, g)
    assert point == 0.25 - 0.75  # exact in binary
    # each resample of the best's two seeds has a mean of 0.5, 0.75 or 1 on each task
    assert -0.75 <= low <= point <= high <= -0.25
    assert low < point < high  # the two seeds differ, so the interval is not a point


def best_setting(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    """``recipes/best_setting.py args`` in this process: (exit status, stdout, stderr)."""
    monkeypatch.setattr(sys, "argv", ["best_setting.py", *args])
    try:
        recipe.main()
        status = 0
    except SystemExit as stop:
        status = stop.code
    out, err = capsys.readouterr()
    return status, out, err


def test_recipe_marks_a_partial_grid_and_refuses_it_when_asked(tmp_path, monkeypatch, capsys):
    for task in TASKS:
        publish(tmp_path / "fig5_1", task, "d_coach", 0.1, 15000, [[1.0], [0.5]])
    out, root = tmp_path / "best", str(tmp_path / "fig5_1")
    status, stdout, _ = best_setting(
        monkeypatch, capsys, root, "--out", str(out), "--resamples", "100"
    )
    assert status == 0
    assert "PROVISIONAL" in stdout and "bd_coach e=0.01 K=15000 on plate-slide" in stdout
    # no cell of BD-COACH: no override for it (the experiment config's value stands)
    assert stdout.rstrip().endswith(
        "fig5_3 best.d_coach.error_magnitude=0.1 best.d_coach.buffer_size=15000"
    )
    with out.with_suffix(".csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * len(CANDIDATES)
    assert rows[len(CANDIDATES)]["score"] == "0.750"
    status, _, err = best_setting(monkeypatch, capsys, root, "--out", str(out), "--complete")
    assert status == 2 and "27 of the 30 cells" in err
    status, _, err = best_setting(monkeypatch, capsys, str(tmp_path / "nothing"))
    assert status == 2 and "not a folder" in err


def test_a_partial_grid_compares_candidates_on_the_tasks_they_share(tmp_path):
    # e = 0.1 beats e = 0.01 on both tasks they share; e = 0.01 lacks the hard task, where
    # e = 0.1 scores low. The mean over its own tasks would put e = 0.01 first (0.9 > 0.7).
    for task, (good, hard) in zip(TASKS, ((0.95, 0.9), (0.2, None), (0.95, 0.9))):
        publish(tmp_path, task, "bd_coach", 0.1, 15000, [[good]] * 2)
        if hard is not None:
            publish(tmp_path, task, "bd_coach", 0.01, 15000, [[hard]] * 2)
    (bd,) = choose(read_cells([tmp_path]), methods=("bd_coach",))
    by_setting = {(c.error_magnitude, c.buffer_size): c for c in bd.ranked}
    assert by_setting[(0.01, 15000)].score > by_setting[(0.1, 15000)].score
    assert (bd.best.error_magnitude, bd.best.buffer_size) == (0.1, 15000)
    assert not bd.complete
    assert [c.error_magnitude for c in bd.ranked if c.success] == [0.1, 0.01]
