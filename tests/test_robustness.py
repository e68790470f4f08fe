"""The robustness study: configs/experiment/robustness.yaml and recipes/robustness.py."""

from __future__ import annotations

import csv
import os
import sys
from pathlib import Path

import forked
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_coach.runs.experiment import config_problems

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
from robustness import differences, draw, draw_differences, read_seeds, summarize  # noqa: E402


def compose_study(*overrides: str):
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        return compose("train", overrides=["+experiment=robustness", *overrides])


@pytest.mark.parametrize("method", ["bd_coach", "d_coach"])
def test_the_coach_cells_run_their_seeds_together_at_the_best_e_and_k(method):
    cfg = compose_study(f"method={method}", "teacher.noise={direction_deg:30.0}")
    assert config_problems(cfg) == []
    # each method at Figure 5.3's setting (configs/experiment/fig5_3.yaml), which the two
    # configs must not disagree on
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        best = compose("train", overrides=["+experiment=fig5_3", f"method={method}"])
    assert cfg.num_seeds == 5
    assert (cfg.error_magnitude, cfg.buffer_size) == (best.error_magnitude, best.buffer_size)
    assert cfg.buffer_size == {"bd_coach": 15000, "d_coach": 30000}[method]
    assert cfg.error_magnitude == {"bd_coach": 1.0, "d_coach": 0.1}[method]
    # the swept value merges into the node: the other models stay off
    noise = OmegaConf.to_container(cfg.teacher.noise)
    assert noise == {
        "sign_flip": 0.0,
        "direction_deg": 30.0,
        "missed": 0.0,
        "delay_steps": 0,
        "action_std": 0.0,
    }


def test_the_sweep_holds_the_issues_levels():
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=["+experiment=robustness"], return_hydra_config=True)
    params = cfg.hydra.sweeper.params
    levels = [level.strip("{}").split(":") for level in params["teacher.noise"].split("},{")]
    assert [(k, float(v)) for k, v in levels] == [
        ("sign_flip", 0.0), ("sign_flip", 0.1), ("sign_flip", 0.2), ("sign_flip", 0.3),
        ("direction_deg", 30.0), ("direction_deg", 60.0),
    ]  # fmt: skip
    assert params["env"].split(",") == ["plate_slide", "drawer_open", "button_press_topdown"]


def test_hg_dagger_runs_the_studys_seeds_in_one_job():
    # the study's 5 seeds in one process (torchrl_coach/trainers/vectorized_hg_dagger.py), or
    # one seed per job as a multirun
    assert config_problems(compose_study("method=hg_dagger")) == []
    assert config_problems(compose_study("method=hg_dagger", "num_seeds=1", "seed=3")) == []
    assert config_problems(compose_study("method=hg_dagger", "overlap=true")) == [
        "method=hg_dagger does not run with overlap=true."
    ]


def write_cell(folder: Path, name: str, method: str, noise: dict, seeds: dict[int, list[float]]):
    folder.mkdir(parents=True, exist_ok=True)
    cfg = {
        "env": {"name": "plate_slide"},
        "method": {"name": method},
        "total_steps": 1000 * max(len(v) for v in seeds.values()),
        "teacher": {"noise": {"sign_flip": 0.0, "direction_deg": 0.0, **noise}},
    }
    OmegaConf.save(OmegaConf.create(cfg), folder / f"{name}.yaml")
    with (folder / f"{name}_seeds.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["seed", "step", "success_rate", "cumulative_corrections"] + (
            ["teacher_wrong_correction_steps"] if noise else []
        ))  # fmt: skip
        for seed, curve in seeds.items():
            for i, success in enumerate(curve):
                wrong = [25 * (i + 1)] if noise else []
                writer.writerow([seed, 1000 * (i + 1), success, 100 * (i + 1), *wrong])


def test_the_summary_groups_seeds_by_method_model_and_level(tmp_path):
    cells = tmp_path / "robustness" / "plate-slide"
    write_cell(cells / "bd_coach", "sf0", "bd_coach", {}, {0: [0.0, 1.0], 1: [0.5, 0.5]})
    write_cell(cells / "bd_coach", "sf0.2", "bd_coach", {"sign_flip": 0.2}, {0: [0.0, 0.5]})
    # HG-DAgger: one seed per cell
    write_cell(cells / "hg_dagger", "sf0_s0", "hg_dagger", {}, {0: [1.0, 1.0]})
    write_cell(cells / "hg_dagger", "sf0_s1", "hg_dagger", {}, {1: [0.5, 1.0]})
    groups = read_seeds([tmp_path])
    # the noiseless cell is the level-0 point of every model
    assert (
        groups["plate-slide", "bd_coach", "sign_flip", 0.0, 2000]
        == groups["plate-slide", "bd_coach", "direction_deg", 0.0, 2000]
    )
    assert sorted(groups["plate-slide", "hg_dagger", "sign_flip", 0.0, 2000]) == [0, 1]
    rows = {(r["method"], r["noise"], r["level"]): r for r in summarize(groups, 200, 0)}
    bd = rows["bd_coach", "sign_flip", 0.0]
    # seeds' means over all evaluations: 0.5 and 0.5; finals 1.0 and 0.5
    assert bd["success_all_evals_mean"] == 0.5 == bd["success_all_evals_low"]
    assert bd["final_success_mean"] == 0.75 and bd["seeds"] == 2
    assert bd["wrong_correction_steps_share"] == 0.0  # a perfect teacher is never wrong
    noisy = rows["bd_coach", "sign_flip", 0.2]
    assert noisy["success_all_evals_mean"] == 0.25 and noisy["wrong_correction_steps_share"] == 0.25
    assert rows["hg_dagger", "sign_flip", 0.0]["success_all_evals_mean"] == 0.875
    write_cell(cells / "hg_dagger", "again", "hg_dagger", {}, {1: [0.0, 0.0]})
    with pytest.raises(ValueError, match="seed 1 of .* appears in two cells"):
        read_seeds([tmp_path])


def test_differences_against_the_noiseless_level_and_between_methods(tmp_path):
    cells = tmp_path / "robustness" / "plate-slide"
    # seeds' means over all evaluations: BD-COACH 0.5, 1.0, 0.0 without noise, 0.25 at p = 0.2
    write_cell(cells / "bd_coach", "sf0", "bd_coach", {}, {0: [0, 1], 1: [1, 1], 2: [0, 0]})
    write_cell(cells / "bd_coach", "sf0.2", "bd_coach", {"sign_flip": 0.2}, {0: [0.0, 0.5]})
    write_cell(cells / "bd_coach", "dir30", "bd_coach", {"direction_deg": 30.0}, {0: [0, 0]})
    write_cell(cells / "d_coach", "sf0", "d_coach", {}, {0: [1.0, 1.0], 1: [0.0, 1.0]})
    write_cell(cells / "d_coach", "sf0.2", "d_coach", {"sign_flip": 0.2}, {0: [1.0, 0.0]})

    def table():
        rows = differences(read_seeds([tmp_path]), 2000, 0)
        return {(r["a_method"], r["noise"], r["level"], r["difference"]): r for r in rows}

    rows = table()
    bd = rows["bd_coach", "sign_flip", 0.2, "sign_flip=0.2 minus none"]
    assert (bd["a_method"], bd["b_method"], bd["a_seeds"], bd["b_seeds"]) == (
        "bd_coach", "bd_coach", 1, 3,
    )  # fmt: skip
    assert bd["success_all_evals_difference"] == pytest.approx(0.25 - 0.5)
    # the noiseless seeds resampled: 0.25 minus a mean of three draws from {0.5, 1, 0}
    assert -0.75 <= bd["success_all_evals_low"] < -0.25 < bd["success_all_evals_high"] <= 0.25
    assert bd["corrections_difference"] == 0.0  # 100 per evaluation in every cell
    d = rows["d_coach", "sign_flip", 0.2, "sign_flip=0.2 minus none"]
    assert d["success_all_evals_difference"] == pytest.approx(0.5 - 0.75)
    between = rows["bd_coach", "sign_flip", 0.2, "bd_coach minus d_coach"]
    assert between["success_all_evals_difference"] == 0.25 - 0.5
    assert between["success_all_evals_low"] == between["success_all_evals_high"] == -0.25
    # the noiseless cells are compared once, whatever models are swept beside them
    noiseless = [k for k in rows if k[3] == "bd_coach minus d_coach" and k[2] == 0.0]
    assert noiseless == [("bd_coach", "none", 0.0, "bd_coach minus d_coach")]
    assert rows[noiseless[0]]["success_all_evals_difference"] == pytest.approx(0.5 - 0.75)
    assert ("bd_coach", "direction_deg", 30.0, "bd_coach minus d_coach") not in rows
    # a pair's interval comes from its own stream: adding cells does not move it
    write_cell(cells / "hg_dagger", "sf0", "hg_dagger", {}, {0: [1.0, 0.0]})
    again = table()
    assert again["d_coach", "sign_flip", 0.2, "sign_flip=0.2 minus none"] == d
    assert again["bd_coach", "sign_flip", 0.2, "sign_flip=0.2 minus none"] == bd
    assert again["bd_coach", "none", 0.0, "bd_coach minus hg_dagger"]["b_seeds"] == 1
    # the differences figure: one line per method and model, in points, from 0 at level 0
    drawn = draw_differences(differences(read_seeds([tmp_path]), 2000, 0), tmp_path / "diff")
    series = {(d["method"], d["noise"]): (d["level"], d["points"]) for d in drawn}
    assert series["bd_coach", "sign_flip"] == ([0.0, 0.2], [0.0, pytest.approx(-25.0)])
    assert series["bd_coach", "direction_deg"] == ([0.0, 30.0], [0.0, pytest.approx(-50.0)])
    assert series["d_coach", "sign_flip"] == ([0.0, 0.2], [0.0, pytest.approx(-25.0)])
    assert ("d_coach", "direction_deg") not in series  # D-COACH has no 30-degree cell
    assert (tmp_path / "diff.png").stat().st_size > 1000
    # a method keeps its colour from figure to figure, whichever other methods are drawn
    write_cell(cells / "hg_dagger", "sf0.2", "hg_dagger", {"sign_flip": 0.2}, {0: [1.0, 1.0]})
    groups = read_seeds([tmp_path])
    shown = draw(summarize(groups, 200, 0), tmp_path / "success")
    shown_differences = draw_differences(differences(groups, 200, 0), tmp_path / "diff")
    colours = {d["method"]: d["colour"] for d in shown}
    assert colours == {d["method"]: d["colour"] for d in shown_differences}
    assert len(set(colours.values())) == len(colours) == 3
    assert draw_differences([], tmp_path / "none") == []  # no noiseless cell: no figure
    assert not (tmp_path / "none.png").exists()


def test_a_cell_named_by_its_file_is_read_alone(tmp_path):
    # a noiseless cell of another grid as level 0, beside a cell of other settings whose
    # seeds would clash with it if its folder were searched
    grid = tmp_path / "grid" / "bd_coach"
    write_cell(grid, "e0.1", "bd_coach", {}, {0: [1.0, 1.0]})
    write_cell(grid, "e1.0", "bd_coach", {}, {0: [0.0, 0.0]})
    with pytest.raises(ValueError, match="appears in two cells"):
        read_seeds([tmp_path / "grid"])
    study = tmp_path / "study"
    write_cell(study, "sf0.3", "bd_coach", {"sign_flip": 0.3}, {0: [0.5, 0.5]})
    groups = read_seeds([study, grid / "e0.1_seeds.csv"])
    assert groups["plate-slide", "bd_coach", "sign_flip", 0.0, 2000][0]["all"] == 1.0
    assert groups["plate-slide", "bd_coach", "sign_flip", 0.3, 2000][0]["all"] == 0.5


def test_a_tiny_study_through_the_recipe(tmp_path):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    train = [
        sys.executable, str(ROOT / "recipes" / "train.py"), "-m", "+experiment=robustness",
        "env=plate_slide", "method=hg_dagger", "num_seeds=2",
        "teacher.noise={sign_flip:0.3}", "total_steps=100", "eval_interval=50",
        "eval_episodes=1", "env.max_episode_steps=50", "progress=false",
        f"hydra.sweep.dir={tmp_path / 'multirun'}", f"grid.results_dir={tmp_path / 'results'}",
    ]  # fmt: skip
    proc = forked.run(train, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    published = sorted(
        (tmp_path / "results" / "robustness" / "plate-slide" / "hg_dagger").glob("*_seeds.csv")
    )
    assert [p.name for p in published] == ["sf0.3_dir0.0_miss0.0_d0_std0.0_seed0_n2_seeds.csv"]
    out = tmp_path / "summary"
    summary = [sys.executable, str(ROOT / "recipes" / "robustness.py"), str(tmp_path / "results"),
               "--out", str(out), "--resamples", "100"]  # fmt: skip
    proc = forked.run(summary, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with out.with_name("summary.csv").open(newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert (row["method"], row["noise"], row["level"], row["seeds"]) == (
        "hg_dagger",
        "sign_flip",
        "0.3000",
        "2",
    )
    assert 0.0 < float(row["wrong_correction_steps_share"]) <= 1.0
    assert out.with_name("summary.png").stat().st_size > 1000
