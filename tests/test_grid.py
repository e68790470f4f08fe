"""The resumable chapter-5 grid: a fixed sweep dir, finished cells skipped, stopped ones resumed."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import forked
from omegaconf import OmegaConf

from torchrl_coach.runs.tracking import AGGREGATE_PREFIX, read_scalars

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "env=plate_slide",
    "method=bd_coach",
    "num_seeds=2",
    "eval_interval=100",
    "eval_episodes=1",
    "env.max_episode_steps=50",
    "progress=false",
]


def grid_command(tmp: Path, *overrides: str) -> list[str]:
    return [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "-m",
        "+experiment=fig5_1",
        *TINY,
        f"hydra.sweep.dir={tmp / 'multirun'}",
        f"grid.results_dir={tmp / 'results'}",
        *overrides,
    ]


def run(cmd: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    return forked.run(cmd, capture_output=True, text=True, timeout=900, env=env)


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


CELL = "e{e}_K15000_relative_raw_seed0_n2"


def test_grid_publishes_each_cell_and_skips_finished_ones(tmp_path):
    cmd = grid_command(tmp_path, "error_magnitude=0.1,1.0", "total_steps=200")
    first = run(cmd)
    assert first.returncode == 0, first.stderr[-3000:]
    published = tmp_path / "results" / "fig5_1" / "plate-slide" / "bd_coach"
    for e in ("0.1", "1.0"):
        cell = CELL.format(e=e)
        curves = rows(published / f"{cell}.csv")
        by_curve = {c: [r for r in curves if r["curve"] == c] for c in {r["curve"] for r in curves}}
        assert set(by_curve) == {"success_rate", "cumulative_corrections", "feedback_rate"}
        assert [int(r["step"]) for r in by_curve["success_rate"]] == [100, 200]
        assert {r["seeds"] for r in curves} == {"2"}
        assert {r["condition"] for r in curves} == {f"e={e}, K=15000, relative, raw oracle"}
        seeds = rows(published / f"{cell}_seeds.csv")
        assert sorted((int(r["seed"]), int(r["step"])) for r in seeds) == [
            (0, 100), (0, 200), (1, 100), (1, 200),
        ]  # fmt: skip
        # the published mean is the mean of the seeds' corrections
        last = [float(r["cumulative_corrections"]) for r in seeds if r["step"] == "200"]
        mean = float(by_curve["cumulative_corrections"][-1]["mean"])
        assert abs(mean - sum(last) / 2) <= 5e-5  # written with 4 decimals
        assert rows(published / f"{cell}_final.csv")[0]["seeds"] == "2"
        settings = OmegaConf.load(published / f"{cell}.yaml")
        assert settings.teacher.oracle_action == "raw" and "hydra" not in settings
        # where the cell was published is the file's own folder, not a path of this machine
        assert "results_dir" not in settings.grid and settings.grid.figure == "fig5_1"
    # the published seeds give the same curves as the run folders (figures from results/ alone)
    sys.path.insert(0, str(ROOT / "recipes"))
    from compare import per_seed_curves

    from torchrl_coach.runs.results import (
        aggregate,
        find_runs,
        published_curves,
        published_seed_curves,
    )

    from_runs = per_seed_curves(find_runs([tmp_path / "multirun"]))
    from_results = published_seed_curves([tmp_path / "results"])
    assert len(from_results) == 2 and from_results == from_runs
    # Annex B's curve too, to the 4 decimals the cells are written with
    feedback = aggregate(find_runs([tmp_path / "multirun"]), "episode/", "feedback_rate", "index")
    published_feedback = published_curves([tmp_path / "results"], "feedback_rate")
    assert published_feedback.keys() == feedback.keys()
    for group, points in feedback.items():
        got = published_feedback[group]
        assert [(p[0], p[3]) for p in got] == [(p[0], p[3]) for p in points]
        assert all(abs(a[i] - b[i]) <= 5e-5 for a, b in zip(got, points) for i in (1, 2))
    one_cell = published / f"{CELL.format(e='1.0')}_seeds.csv"
    assert list(published_seed_curves([one_cell])) == [
        g for g in from_results if g.condition.startswith("e=1.0")
    ]
    cell_dir = tmp_path / "multirun" / "plate-slide" / "bd_coach" / CELL.format(e="0.1")
    logs = sorted(cell_dir.rglob("logs/scalars/**/*.csv"))  # the aggregate's and the seeds'
    assert any(AGGREGATE_PREFIX in p.relative_to(cell_dir).as_posix() for p in logs)
    before = {p: p.stat().st_mtime_ns for p in logs}

    again = run(cmd)
    assert again.returncode == 0, again.stderr[-3000:]
    log = again.stdout + again.stderr
    assert log.count("already done, skipped") == 2, log[-3000:]
    assert {p: p.stat().st_mtime_ns for p in logs} == before

    # a cell folder made with other settings is refused, naming them
    other = run(grid_command(tmp_path, "error_magnitude=0.1", "total_steps=200", "eval_episodes=2"))
    assert other.returncode != 0
    assert "eval_episodes: 1 there, 2 now" in other.stderr


def test_a_stopped_grid_cell_continues_from_its_checkpoint(tmp_path):
    cmd = grid_command(tmp_path, "error_magnitude=0.1", "total_steps=600")
    cell = tmp_path / "multirun" / "plate-slide" / "bd_coach" / CELL.format(e="0.1")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600
        while not (cell / "checkpoint.pt").is_file() and proc.poll() is None:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    steps = list(read_scalars(cell, prefix=AGGREGATE_PREFIX))
    assert steps and steps[-1] < 600, f"the cell finished before it could be stopped: {steps}"
    assert not (tmp_path / "results").exists()  # nothing published for an unfinished cell

    resumed = run(cmd)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "already done" not in resumed.stdout + resumed.stderr
    assert list(read_scalars(cell, prefix=AGGREGATE_PREFIX)) == list(range(100, 601, 100))
    seeds = rows(tmp_path / "results/fig5_1/plate-slide/bd_coach" / f"{cell.name}_seeds.csv")
    assert len(seeds) == 2 * 6


def test_where_results_are_written_is_not_part_of_a_cell():
    from omegaconf import OmegaConf

    from torchrl_coach.runs.grid import _differences, experiment_settings

    base = {"error_magnitude": 0.1, "logger": {"kind": "csv", "group": None}, "progress": True}
    # overlap=true trains the same tensors (tests/test_vectorized_steps.py): not another cell
    other = {
        "error_magnitude": 0.1,
        "logger": {"kind": "wandb", "group": "g"},
        "progress": False,
        "overlap": True,
    }
    assert (
        _differences(
            experiment_settings(OmegaConf.create(base)),
            experiment_settings(OmegaConf.create(other)),
        )
        == []
    )
    # a teacher without noise is the teacher of cells made before teacher.noise existed
    quiet = dict(base, teacher={"kind": "simulated", "noise": {"sign_flip": 0.0, "missed": 0}})
    before = dict(base, teacher={"kind": "simulated"})
    noisy = dict(base, teacher={"kind": "simulated", "noise": {"sign_flip": 0.1, "missed": 0}})
    settings = [experiment_settings(OmegaConf.create(c)) for c in (quiet, before, noisy)]
    assert _differences(settings[1], settings[0]) == []
    assert _differences(settings[1], settings[2]) == [
        "teacher.noise: None there, {'sign_flip': 0.1, 'missed': 0} now"
    ]
    # a cell made before teacher.oracle_action existed compared the clipped oracle
    raw = experiment_settings(
        OmegaConf.create(dict(quiet, teacher={**quiet["teacher"], "oracle_action": "raw"}))
    )
    assert _differences(settings[1], raw) == ["teacher.oracle_action: 'clipped' there, 'raw' now"]
    # nor did they round BD-COACH's batch labels
    continuous = experiment_settings(
        OmegaConf.create(dict(before, human_model_feedback="continuous"))
    )
    rounded = experiment_settings(OmegaConf.create(dict(before, human_model_feedback="rounded")))
    assert _differences(settings[1], continuous) == []
    assert _differences(settings[1], rounded) == ["human_model_feedback: None there, 'rounded' now"]
    changed = dict(other, error_magnitude=1.0)
    assert _differences(
        experiment_settings(OmegaConf.create(base)), experiment_settings(OmegaConf.create(changed))
    ) == ["error_magnitude: 0.1 there, 1.0 now"]


def test_a_many_seeds_folder_of_either_layout_tells_its_last_evaluation(tmp_path):
    # Folders made before the aggregate was logged hold aggregate.csv; resumed by today's
    # recipe, their later evaluations go to the folder's logs: the last step is in either.
    from hydra import compose, initialize_config_dir

    from torchrl_coach.runs.grid import GridCell
    from torchrl_coach.runs.tracking import make_loggers

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=["+experiment=fig5_1", *TINY, "total_steps=300"])
    cell = GridCell(tmp_path / CELL.format(e="0.1"), cfg)
    cell.run_dir.mkdir()
    assert cell.trained_steps() is None  # no run of the cell there
    OmegaConf.save(cfg, cell.run_dir / "config.yaml")
    assert cell.trained_steps() == 0 and not cell.finished()
    with (cell.run_dir / "aggregate.csv").open("w") as f:
        f.write("step,num_seeds,success_rate_mean\n100,2,0.0\n200,2,0.5\n")
    assert cell.trained_steps() == 200 and not cell.finished()
    loggers = make_loggers(cfg, cell.run_dir, name=cell.name, csv_only=True)
    loggers[0].log_metrics({f"{AGGREGATE_PREFIX}num_seeds": 2.0}, step=300)
    assert cell.trained_steps() == 300 and cell.finished()
    (cell.run_dir / "aggregate.csv").unlink()  # today's layout alone
    assert cell.trained_steps() == 300


def test_published_curves_pool_the_cells_of_one_group(tmp_path):
    from torchrl_coach.runs.results import published_curves

    header = "curve,task,method,condition,step,mean,std,seeds\n"
    for seed, rate in ((0, 10.0), (1, 30.0)):  # one cell per seed, as HG-DAgger's are
        base = tmp_path / f"cell_seed{seed}_n1"
        (base.parent / f"{base.name}_seeds.csv").write_text("seed,step\n")
        (base.parent / f"{base.name}.csv").write_text(
            header
            + f'feedback_rate,plate-slide,hg_dagger,"relative, raw oracle",1,{rate},0.0,1\n'
            + f'success_rate,plate-slide,hg_dagger,"relative, raw oracle",100,{rate},0.0,1\n'
        )
    ((group, points),) = published_curves([tmp_path], "feedback_rate").items()
    assert group.method == "hg_dagger"
    # the two seeds together: mean 20, population standard deviation 10 (as mean_std's)
    assert points == [(1, 20.0, 10.0, 2)]
