"""recipes/compare.py: bootstrap intervals and success against the teacher's effort."""

import csv
import math
import subprocess
import sys
from pathlib import Path

import forked
import pytest
import torch
from omegaconf import OmegaConf
from test_plot import fake_run

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
from compare import bootstrap_interval, first_reach  # noqa: E402


def compare(*args: str) -> subprocess.CompletedProcess:
    return forked.run(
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
    # and at another threshold epsilon than the default
    OmegaConf.save(OmegaConf.merge(OmegaConf.load(config), {"teacher": {"epsilon": 0.3}}), config)
    run_config.cache_clear()
    assert group_of(tmp_path / "sim").condition.endswith(
        ", raw oracle, alpha 0.3 tau 1.5e-05, epsilon 0.3, no velocities"
    )


def test_bootstrap_difference():
    from torchrl_coach.runs.results import bootstrap_difference

    g = torch.Generator().manual_seed(0)
    # constant samples: the difference is exact and every resample gives it
    assert bootstrap_difference([1.0] * 5, [0.25] * 3, 100, g) == (0.75, 0.75, 0.75)
    d, lo, hi = bootstrap_difference([0.0, 1.0] * 10, [0.0, 1.0] * 10, 4000, g)
    assert d == 0.0
    # two independent means of 20 fair coin flips: the difference's standard error is
    # sqrt(2 * 0.25 / 20) = 0.158, so the 95 % interval is about -+0.31 (resampling one
    # sample only would give -+0.22); 0.06 leaves several standard errors of the
    # 4000-resample quantile estimate
    assert abs(lo + 0.31) <= 0.06 and abs(hi - 0.31) <= 0.06
    with pytest.raises(ValueError, match="both samples need values"):
        bootstrap_difference([], [1.0], 10, g)


def test_differences_of_groups_one_factor_apart():
    from compare import differences, one_factor_apart

    from torchrl_coach.runs.results import Group

    bd, d = (Group("plate-slide", m, "e=0.1, K=15000, relative") for m in ("bd_coach", "d_coach"))
    small_e = Group("plate-slide", "d_coach", "e=0.01, K=15000, relative")
    two_apart = Group("plate-slide", "bd_coach", "e=0.01, K=3000, relative")
    other_task = Group("drawer-open", "d_coach", "e=0.1, K=15000, relative")
    assert one_factor_apart(bd, d) == "BD-COACH minus D-COACH"
    assert one_factor_apart(small_e, d) == "e=0.01 minus e=0.1"
    assert one_factor_apart(two_apart, small_e) is None  # method and K
    assert one_factor_apart(two_apart, d) is None
    assert one_factor_apart(d, other_task) is None
    coarse = Group("plate-slide", "d_coach", "e=0.1, K=15000, relative, epsilon 0.3")
    assert one_factor_apart(coarse, d) == "with epsilon 0.3 minus without"
    assert one_factor_apart(d, coarse) == "without epsilon 0.3 minus with"
    assert one_factor_apart(coarse, small_e) is None  # e and epsilon
    # the baselines: a setting one method does not have is not a factor
    coach = Group("plate-slide", "coach", "e=0.1, relative")
    dagger = Group("plate-slide", "dagger", "T=5000, p=0.5 decay, relative")
    assert one_factor_apart(coach, bd) == "COACH minus BD-COACH"
    assert one_factor_apart(dagger, d) == "DAgger minus D-COACH"
    assert one_factor_apart(dagger, coach) == "DAgger minus COACH"
    assert one_factor_apart(coach, small_e) is None  # method and e
    assert one_factor_apart(coach, coarse) is None  # method and epsilon
    assert one_factor_apart(Group("plate-slide", "coach", "e=0.01, relative"), coach) == (
        "e=0.01 minus e=0.1"
    )
    # Figure 5.3: each method at its own (e, K); the observation must still agree
    bd_best = Group("plate-slide", "bd_coach", "e=1.0, K=15000, absolute, raw oracle")
    d_best = Group("plate-slide", "d_coach", "e=0.1, K=30000, absolute, raw oracle")
    d_relative = Group("plate-slide", "d_coach", "e=0.1, K=30000, relative, raw oracle")
    assert one_factor_apart(bd_best, d_best) is None
    assert one_factor_apart(bd_best, d_best, own_settings=True) == "BD-COACH minus D-COACH"
    assert one_factor_apart(bd_best, d_relative, own_settings=True) is None
    assert one_factor_apart(two_apart, d, own_settings=True) == "BD-COACH minus D-COACH"
    assert one_factor_apart(d_best, d_relative, own_settings=True) == "absolute minus relative"

    def curve(successes: list[float], corrections: float) -> list:
        return [(100 * (i + 1), corrections * (i + 1), s) for i, s in enumerate(successes)]

    curves = {
        bd: [curve([0.0, 1.0, 1.0], 10.0), curve([0.0, 1.0, 1.0], 10.0)],
        # an unfinished seed: nothing past step 200 (the marker compare.py appends)
        d: [curve([1.0, 1.0, 1.0], 12.0), curve([0.5, 1.0], 12.0) + [(200, math.inf, math.nan)]],
        two_apart: [curve([1.0, 1.0, 1.0], 1.0)],
        other_task: [curve([1.0, 1.0, 1.0], 1.0)],
    }
    rows = differences(curves, 50, seed=0)
    assert [(r["a_method"], r["b_method"]) for r in rows] == [("bd_coach", "d_coach")]
    (row,) = rows
    assert (row["evaluations"], row["last_step"]) == (2, 200)  # the steps every seed has
    # per seed over steps 100 and 200: BD-COACH 0.5 and 0.5, D-COACH 1.0 and 0.75
    assert row["success_all_evals_difference"] == 0.5 - 0.875
    assert row["effort_at_last_step_difference"] == 20.0 - 24.0
    assert row["effort_at_last_step_low"] == row["effort_at_last_step_high"] == -4.0
    # each pair resamples from its own stream: adding a group leaves the others' intervals be
    curves[bd] = [curve([0.0, 1.0, 1.0], 10.0), curve([1.0, 0.0, 1.0], 11.0)]
    alone = differences(curves, 200, seed=0)
    curves[small_e] = [curve([0.0, 0.0, 1.0], 20.0)] * 2
    grown = differences(curves, 200, seed=0)
    assert len(grown) == len(alone) + 1 and alone[0] in grown
    assert alone[0]["success_all_evals_low"] < alone[0]["success_all_evals_high"]  # not constant


def test_bd_coach_with_rounded_labels_is_a_group_one_factor_from_the_thesis_update(tmp_path):
    from compare import one_factor_apart

    from torchrl_coach.runs.results import group_of

    for name, feedback in (("cont", "continuous"), ("round", "rounded")):
        fake_run(tmp_path / name, "bd_coach", [0.0])
        config = tmp_path / name / "config.yaml"
        merged = OmegaConf.merge(OmegaConf.load(config), {"human_model_feedback": feedback})
        OmegaConf.save(merged, config)
    a, b = group_of(tmp_path / "round"), group_of(tmp_path / "cont")
    assert a.condition == b.condition.replace("K=15000", "K=15000, rounded H")
    assert one_factor_apart(a, b) == "with rounded H minus without"


def test_hg_dagger_runs_carry_no_e_or_k_and_are_drawn(tmp_path):
    from compare import one_factor_apart

    from torchrl_coach.runs.results import group_of

    for method in ("hg_dagger", "d_coach"):
        fake_run(tmp_path / method, method, [0.0])
    hg, d = group_of(tmp_path / "hg_dagger"), group_of(tmp_path / "d_coach")
    # HG-DAgger reads neither e nor K (its data set keeps every intervention)
    assert hg.condition == d.condition.replace("e=0.1, K=15000, ", "")
    assert "e=" not in hg.condition and "K=" not in hg.condition
    assert one_factor_apart(hg, d) == "HG-DAgger minus D-COACH"
    # and both figures draw them, HG-DAgger's dash pattern included
    proc = compare(str(tmp_path), "--out", str(tmp_path / "fig" / "x"), "--resamples", "50")
    assert proc.returncode == 0, proc.stderr
    plot = forked.run(
        [
            sys.executable,
            str(ROOT / "recipes" / "plot.py"),
            str(tmp_path),
            "--out",
            str(tmp_path / "p"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "fig" / "x.png").stat().st_size > 1000
    assert (tmp_path / "p_success.png").stat().st_size > 1000


def test_runs_of_another_buffer_sampling_rate_are_a_group_one_factor_apart(tmp_path):
    from compare import one_factor_apart

    from torchrl_coach.runs.results import group_of

    for name, b in (("thesis", 10), ("often", 2)):
        fake_run(tmp_path / name, "bd_coach", [0.0])
        config = tmp_path / name / "config.yaml"
        OmegaConf.save(OmegaConf.merge(OmegaConf.load(config), {"buffer_sampling_rate": b}), config)
    often, thesis = group_of(tmp_path / "often"), group_of(tmp_path / "thesis")
    assert "b " not in thesis.condition  # the thesis' b is not named
    assert often.condition == thesis.condition.replace("K=15000", "K=15000, b 2")
    assert one_factor_apart(often, thesis) == "with b 2 minus without"


def test_dagger_runs_with_more_passes_per_iteration_are_a_group_of_their_own(tmp_path):
    from torchrl_coach.runs.results import group_of

    for name, epochs in (("one", 1), ("five", 5)):
        fake_run(tmp_path / name, "dagger", [0.0])
        config = tmp_path / name / "config.yaml"
        dagger = OmegaConf.load(ROOT / "configs" / "method" / "dagger.yaml").dagger
        dagger.epochs = epochs
        OmegaConf.save(OmegaConf.merge(OmegaConf.load(config), {"dagger": dagger}), config)
    one, five = group_of(tmp_path / "one"), group_of(tmp_path / "five")
    assert "epochs" not in one.condition
    assert five.condition == one.condition.replace("p=0.5 decay", "p=0.5 decay, 5 epochs")


def test_runs_of_another_kuka_strategy_are_a_group_one_factor_apart(tmp_path):
    from compare import one_factor_apart

    from torchrl_coach.runs.results import group_of

    for name, strategy in (("reactive", "reactive"), ("smooth", "smooth")):
        fake_run(tmp_path / name, "d_coach", [0.0])
        config = tmp_path / name / "config.yaml"
        env = {"name": "kuka-park-box", "max_episode_steps": 720, "strategy": strategy}
        OmegaConf.save(OmegaConf.merge(OmegaConf.load(config), {"env": env}), config)
    reactive, smooth = group_of(tmp_path / "reactive"), group_of(tmp_path / "smooth")
    assert "strategy" not in reactive.condition  # the default is not named
    assert smooth.condition == reactive.condition.replace(
        "raw oracle", "raw oracle, smooth strategy"
    )
    assert one_factor_apart(smooth, reactive) == "with smooth strategy minus without"
