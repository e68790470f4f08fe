"""recipes/compare.py: bootstrap intervals and success against the teacher's effort."""

import csv
import subprocess
import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf
from test_plot import fake_run

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
from compare import bootstrap_interval, first_reach  # noqa: E402


def compare(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "compare.py"), *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_bootstrap_interval():
    g = torch.Generator().manual_seed(0)
    assert bootstrap_interval([0.5, 0.5, 0.5], 100, g) == (0.5, 0.5, 0.5)  # exact in binary
    m, lo, hi = bootstrap_interval([0.0, 1.0] * 10, 4000, g)
    assert m == 0.5
    # the mean of 20 fair coin flips: standard error 0.5 / sqrt(20) = 0.112, so the 95 %
    # interval is about 0.5 -+ 0.22; a resample mean moves in steps of 1/20
    assert 0.25 <= lo <= 0.33 and 0.67 <= hi <= 0.75


def test_first_reach():
    curve = [(1000, 100.0, 0.2), (2000, 250.0, 0.9), (3000, 400.0, 1.0)]
    assert first_reach(curve, 0.9) == (2000, 250.0)
    assert first_reach(curve, 1.0) == (3000, 400.0)
    assert first_reach(curve[:1], 0.9) is None


def test_compare_against_effort(tmp_path):
    # fake_run: corrections 100 * (i + 1) * len(method) at step 1000 * (i + 1)
    for name, success in (("a", [0.2, 0.6, 1.0]), ("b", [0.4, 1.0, 1.0])):
        fake_run(tmp_path / "runs" / name, "dagger", success)  # effort 600, 1200, 1800
        config = tmp_path / "runs" / name / "config.yaml"  # with the dagger.* settings
        dagger = OmegaConf.load(ROOT / "configs" / "method" / "dagger.yaml")
        OmegaConf.save(
            OmegaConf.merge(OmegaConf.load(config), dagger, {"total_steps": 3000}), config
        )
    fake_run(tmp_path / "runs" / "c", "coach", [0.0, 0.2, 0.4])  # effort 500, 1000, 1500
    out = tmp_path / "fig" / "x"
    proc = compare(str(tmp_path / "runs"), "--out", str(out), "--resamples", "500")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "fig" / "x.png").stat().st_size > 1000
    effort = list(csv.DictReader((tmp_path / "fig" / "x_effort.csv").open()))
    dagger = {int(r["effort"]): r for r in effort if r["method"] == "dagger"}
    assert 500 not in dagger  # no dagger evaluation within 500 labels
    assert float(dagger[1000]["mean"]) == 0.3 and dagger[1000]["seeds"] == "2"
    assert float(dagger[2000]["mean"]) == 1.0
    coach = {int(r["effort"]): r for r in effort if r["method"] == "coach"}
    assert float(coach[500]["mean"]) == 0.0 and float(coach[1000]["mean"]) == 0.2
    # the coach run stopped at step 3000 of its 75000 (1500 corrections): nothing said beyond
    assert max(coach) == 1000
    summary = {r["method"]: r for r in csv.DictReader((tmp_path / "fig" / "x_summary.csv").open())}
    assert summary["dagger"]["seeds_reaching_threshold"] == "2"
    # seed a reaches 0.9 at step 3000 (1800 labels), seed b at 2000 (1200 labels)
    assert float(summary["dagger"]["effort_to_threshold_mean"]) == 1500.0
    assert summary["coach"]["seeds_reaching_threshold"] == "0"
    assert (
        "| plate-slide | DAgger | T=5000, p=0.5 decay, relative, raw oracle | 2 | 3000 |"
        in proc.stdout
    )


def test_taught_success_curve(tmp_path):
    from torchrl.record.loggers import CSVLogger

    from torchrl_coach.runs.results import taught_success_curve

    fake_run(tmp_path / "run", "bd_coach", [0.0, 0.0, 0.0])  # evaluations at 1000, 2000, 3000
    logger = CSVLogger(exp_name="logs", log_dir=str(tmp_path / "run"))
    # training episodes ending at these steps, with these success flags
    ended = [(300, 0), (700, 0), (1000, 1), (1400, 1), (1800, 1), (2000, 0), (2600, 1)]
    for step, success in ended:
        logger.log_scalar("episode/success", float(success), step=step)
    curve = taught_success_curve(tmp_path / "run", episodes=3)
    # by 1000: episodes 300, 700, 1000 (an episode ending at the evaluation step counts);
    # by 2000: 1400, 1800, 2000; by 3000: 1800, 2000, 2600
    # fake_run: 100 * (i + 1) * len("bd_coach") corrections
    assert [(s, e) for s, e, _ in curve] == [(1000, 800.0), (2000, 1600.0), (3000, 2400.0)]
    assert [3 * x for _, _, x in curve] == [1.0, 2.0, 2.0]  # exact: sums of 0s and 1s
    # 5 episodes: none by 1000 (3 ended), then 5 and 7
    assert [(s, 5 * x) for s, _, x in taught_success_curve(tmp_path / "run", 5)] == [
        (2000, 3.0),
        (3000, 4.0),
    ]
    out = str(tmp_path / "fig" / "x")
    proc = compare(str(tmp_path), "--out", out, "--resamples", "50", "--taught-episodes", "3")
    assert proc.returncode == 0, proc.stderr
    steps = list(csv.DictReader((tmp_path / "fig" / "x_steps.csv").open()))
    assert [(int(r["step"]), round(3 * float(r["mean"]))) for r in steps] == [
        (1000, 1),
        (2000, 2),
        (3000, 2),
    ]
    bad = compare(str(tmp_path), "--taught-episodes", "0")
    assert bad.returncode == 2 and "--taught-episodes must be >= 1, got 0" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_runs_of_the_person_like_teacher_are_a_group_of_their_own(tmp_path):
    from torchrl_coach.runs.results import group_of, run_config

    for name, kind in (("sim", "simulated"), ("person", "person")):
        fake_run(tmp_path / name, "bd_coach", [0.0])
        config = tmp_path / name / "config.yaml"
        teacher = {"kind": kind, "alpha": 0.02 if kind == "person" else 0.9}
        OmegaConf.save(OmegaConf.merge(OmegaConf.load(config), {"teacher": teacher}), config)
    assert group_of(tmp_path / "sim").condition.endswith(", raw oracle")
    assert group_of(tmp_path / "person").condition.endswith(", person-like teacher, alpha 0.02")
    # the simulated teacher at another rate than the thesis' P_h, and without velocities
    config = tmp_path / "sim" / "config.yaml"
    changed = {"teacher": {"alpha": 0.3}, "env": {"env_kwargs": {"observation_velocity": False}}}
    OmegaConf.save(OmegaConf.merge(OmegaConf.load(config), changed), config)
    run_config.cache_clear()  # the config was read above
    assert group_of(tmp_path / "sim").condition.endswith(
        ", raw oracle, alpha 0.3 tau 1.5e-05, no velocities"
    )
