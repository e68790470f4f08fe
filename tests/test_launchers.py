"""Two-job multiruns of recipes/train.py through Hydra's launcher plugins (joblib and Ray).

The same command runs a figure's grid on a SLURM cluster (hydra/launcher=submitit_slurm) or a
Ray cluster (hydra/launcher=ray); these tests run the local launchers end to end and check that
both jobs' run folders arrive with their evaluation CSVs.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_coach.runs.tracking import read_scalars

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "seed=0,1",
    "total_steps=200",
    "eval_interval=100",
    "eval_episodes=1",
    "env.max_episode_steps=50",  # a short evaluation episode
    "progress=false",
    "checkpoint=false",
]


def multirun(sweep_dir: Path, *overrides: str, prefix: tuple[str, ...] = (), env=None) -> str:
    """Runs the recipe with ``-m``; returns its output (stdout + stderr)."""
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", **(env or {})}
    env.pop("WANDB_API_KEY", None)
    cmd = [
        *prefix,
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "-m",
        f"hydra.sweep.dir={sweep_dir}",
        *TINY,
        *overrides,
    ]
    # A guard against a hung cluster, not a speed check: on a 2-core machine busy with two
    # training jobs, starting Ray and its two jobs took longer than 240 s. A fresh interpreter,
    # not tests/forked.py: a launcher's own worker processes (joblib's loky pool, Ray's) are
    # what is tested, and the joblib pool of a forked parent took minutes to wind down.
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-4000:]
    return output


def check_both_jobs(sweep_dir: Path) -> None:
    for num, seed in ((0, 0), (1, 1)):
        run = sweep_dir / f"{num}_plate-slide_bd_coach_seed{seed}"
        assert (run / "config.yaml").is_file(), sorted(p.name for p in sweep_dir.iterdir())
        assert f"seed: {seed}\n" in (run / "config.yaml").read_text()
        evals = read_scalars(run, prefix="eval/")
        assert list(evals) == [100, 200]
        assert all(0.0 <= row["success_rate"] <= 1.0 for row in evals.values())
        assert 0 < evals[200]["cumulative_corrections"] <= 200
        assert (run / "models.pt").is_file()


TASKS = "plate_slide,drawer_open,button_press_topdown"
GRIDS = {  # figure -> (the swept key, its values, the cell shared with the others first)
    "fig5_1": ("error_magnitude", "0.1,0.01,1.0"),
    "fig5_2": ("buffer_size", "15000,3000,30000"),
    "fig5_3": ("observation", "relative,absolute"),
}


@pytest.mark.parametrize("figure", sorted(GRIDS))
def test_figure_configs_sweep_the_thesis_grid(figure):
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", [f"+experiment={figure}"], return_hydra_config=True)
        key, values = GRIDS[figure]
        assert dict(cfg.hydra.sweeper.params) == {
            "env": TASKS,
            "method": "bd_coach,d_coach",
            key: values,
        }
        assert next(iter(cfg.hydra.sweeper.params)) == key  # outermost: its first value first
        assert (cfg.num_seeds, cfg.total_steps, cfg.eval_episodes) == (20, 75000, 5)
        assert (cfg.teacher.alpha, cfg.teacher.tau) == (0.9, 1.5e-5)
        assert cfg.teacher.oracle_action == "raw"  # the thesis' teacher
        # one fixed sweep dir for the three figures, whose common cells thus coincide
        assert cfg.hydra.sweep.dir == "multirun/chapter5" and cfg.grid.figure == figure
        fixed = {"fig5_1": ("buffer_size", 15000), "fig5_2": ("error_magnitude", 0.1)}
        if figure in fixed:
            assert cfg[fixed[figure][0]] == fixed[figure][1]
            assert cfg.observation == "relative"
        else:  # each job takes its own method's best e and K
            other_best = ["best.d_coach.error_magnitude=1.0", "best.d_coach.buffer_size=3000"]
            d_coach = compose("train", [f"+experiment={figure}", "method=d_coach", *other_best])
            bd_coach = compose("train", [f"+experiment={figure}", "method=bd_coach", *other_best])
            # the default method, BD-COACH, at its choice (docs/results.md "Figure 5.3")
            assert (cfg.error_magnitude, cfg.buffer_size) == (1.0, 15000)
            assert (d_coach.error_magnitude, d_coach.buffer_size) == (1.0, 3000)
            assert (bd_coach.error_magnitude, bd_coach.buffer_size) == (1.0, 15000)


def test_baselines_config_trains_figure_5_1s_e_0_1_cells_with_the_other_methods():
    from torchrl_coach.runs.grid import experiment_settings

    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", ["+experiment=baselines"], return_hydra_config=True)
        assert dict(cfg.hydra.sweeper.params) == {
            "env": TASKS,
            "method": "coach",
            "error_magnitude": "0.1",
        }
        assert cfg.grid.figure == "baselines" and cfg.hydra.sweep.dir == "multirun/baselines"
        assert cfg.num_seeds == 10
        overrides = ["error_magnitude=0.1", "method=coach", "num_seeds=10"]
        fig5_1 = compose("train", ["+experiment=fig5_1", *overrides])
        baselines = compose("train", ["+experiment=baselines", *overrides])
    # the same training as a Figure 5.1 cell of that method (what differs says where it goes)
    assert experiment_settings(baselines) == experiment_settings(fig5_1)


def test_joblib_launcher_runs_two_jobs(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher", reason='pip install -e ".[test]"')
    out = multirun(tmp_path, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert "Joblib.Parallel(n_jobs=2" in out  # the jobs went through joblib, not the basic launcher
    check_both_jobs(tmp_path)


def _loopback_namespace() -> list[str] | None:
    """A command prefix running its command in a new network namespace with loopback only.

    Ray's servers listen on every interface of the machine; in a namespace of its own the
    only interface is the loopback, so nothing outside the machine can reach the test cluster.
    """
    unshare = shutil.which("unshare")
    ip = shutil.which("ip", path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin")
    if unshare is None or ip is None:
        return None
    prefix = [unshare, "--net", "--map-root-user", "sh", "-c", f'{ip} link set lo up && exec "$@"']
    prefix.append("sh")  # $0 of the inline script
    probe = subprocess.run([*prefix, "true"], capture_output=True, timeout=30)
    return prefix if probe.returncode == 0 else None


def _processes_mentioning(text: str) -> list[str]:
    out = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if text in line]


def test_ray_launcher_runs_two_jobs_on_a_local_cluster(tmp_path):
    if importlib.util.find_spec("ray") is None:
        pytest.skip('Ray is not installed: pip install -e ".[test]"')
    pytest.importorskip("hydra_plugins.hydra_ray_launcher._core", reason="hydra-ray-launcher")
    prefix = _loopback_namespace()
    if prefix is None:
        pytest.skip("cannot confine the local Ray cluster to loopback (needs unshare and ip)")
    # A short folder of its own: Ray's unix sockets live under it (paths of <= 107 bytes).
    ray_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    try:
        out = multirun(
            tmp_path / "sweep",
            "hydra/launcher=ray",
            # hydra-ray-launcher calls ray.init(**init): address=None starts a local cluster
            # that lives as long as the multirun's process.
            "++hydra.launcher.ray.init.num_cpus=2",
            "++hydra.launcher.ray.init.include_dashboard=false",
            f"++hydra.launcher.ray.init._temp_dir={ray_tmp}",
            prefix=tuple(prefix),
            # No token file in ~/.ray and no usage report: the cluster is private to the test.
            env={"RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"},
        )
        assert "Ray Launcher is launching 2 jobs" in out
        assert "Started a local Ray instance" in out
        check_both_jobs(tmp_path / "sweep")
        # Ray's shutdown is slower on a busy machine; the bound only catches a cluster left behind
        deadline = time.monotonic() + 120
        while _processes_mentioning(ray_tmp) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert not _processes_mentioning(ray_tmp), "the local Ray cluster outlived the multirun"
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
