import csv
import sys
from pathlib import Path

import forked
from omegaconf import OmegaConf
from torchrl.record.loggers.csv import CSVLogger

ROOT = Path(__file__).resolve().parents[1]


def fake_run(folder: Path, method: str, success: list[float]) -> None:
    """A run folder as recipes/train.py writes it, with made-up numbers."""
    folder.mkdir(parents=True)
    cfg = OmegaConf.load(ROOT / "configs" / "train.yaml")
    cfg.env = {"name": "plate-slide", "max_episode_steps": 500}
    cfg.method = {"name": method}
    OmegaConf.save(cfg, folder / "config.yaml")
    logger = CSVLogger(exp_name="logs", log_dir=str(folder))
    for i, value in enumerate(success):
        logger.log_scalar("eval/success_rate", value, step=1000 * (i + 1))
        logger.log_scalar(
            "eval/cumulative_corrections", 100 * (i + 1) * len(method), 1000 * (i + 1)
        )
        logger.log_scalar("episode/feedback_rate", 50.0 - 10 * i, step=100 * (i + 1))
        logger.log_scalar("episode/index", i + 1, step=100 * (i + 1))


def test_plot_aggregates_seeds(tmp_path):
    fake_run(tmp_path / "runs" / "a", "bd_coach", [0.2, 0.6, 1.0])
    fake_run(tmp_path / "runs" / "b", "bd_coach", [0.4, 0.8, 1.0])
    fake_run(tmp_path / "runs" / "c", "d_coach", [0.0, 0.2, 0.4])
    out = tmp_path / "fig" / "x"
    proc = forked.run(
        [
            sys.executable,
            str(ROOT / "recipes" / "plot.py"),
            str(tmp_path / "runs"),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    for name in ("x_success.png", "x_success.pdf", "x_feedback.png", "x_feedback.pdf"):
        assert (tmp_path / "fig" / name).stat().st_size > 1000
    rows = list(csv.DictReader((tmp_path / "fig" / "x_success.csv").open()))
    bd = [r for r in rows if r["method"] == "bd_coach"]
    assert [(int(r["step"]), float(r["mean"]), int(r["seeds"])) for r in bd] == [
        (1000, 0.3, 2),
        (2000, 0.7, 2),
        (3000, 1.0, 2),
    ]
    assert float(bd[0]["std"]) == 0.1
    final = {r["method"]: r for r in csv.DictReader((tmp_path / "fig" / "x_final.csv").open())}
    assert final["bd_coach"]["seeds"] == "2" and final["d_coach"]["seeds"] == "1"
    assert float(final["bd_coach"]["final_success_mean"]) == 1.0
    # last-5 mean over the 3 evaluations each seed has: (0.2+0.6+1)/3 and (0.4+0.8+1)/3
    assert abs(float(final["bd_coach"]["last5_success_mean"]) - 4.0 / 6) < 1e-4
    assert abs(float(final["d_coach"]["all_evals_success_mean"]) - 0.2) < 1e-4
    assert float(final["d_coach"]["corrections_mean"]) == 300 * len("d_coach")
    assert "| plate-slide | BD-COACH |" in proc.stdout


def test_moving_average_is_a_trailing_mean():
    sys.path.insert(0, str(ROOT / "recipes"))
    try:
        from plot import moving_average
    finally:
        sys.path.pop(0)
    assert moving_average([2.0, 4.0, 6.0, 8.0], 2) == [2.0, 3.0, 5.0, 7.0]
    assert moving_average([1.0, 5.0], 1) == [1.0, 5.0]


def test_plot_selects_runs_by_config(tmp_path):
    fake_run(tmp_path / "runs" / "a", "bd_coach", [0.2, 0.6, 1.0])
    fake_run(tmp_path / "runs" / "c", "d_coach", [0.0, 0.2, 0.4])
    out = tmp_path / "fig" / "x"
    cmd = [sys.executable, str(ROOT / "recipes" / "plot.py"), str(tmp_path / "runs")]
    proc = forked.run(
        [*cmd, "--out", str(out), "--select", "method=d_coach,error_magnitude=0.10"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((tmp_path / "fig" / "x_final.csv").open()))
    assert [r["method"] for r in rows] == ["d_coach"]
    proc = forked.run(
        [*cmd, "--out", str(out), "--select", "buffer_size=3000"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0 and "matching --select" in proc.stderr
    proc = forked.run(
        [*cmd, "--select", "buffer_size"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode != 0 and "key=value" in proc.stderr
