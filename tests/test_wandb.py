"""W&B tracking, offline: the runs written are read back and checked (no account, no network).

Each run's ``.wandb`` file is parsed with the W&B SDK's reader (torchrl_coach.runs.wandb_runs):
config columns, group, name, job type, tags, the step axis, history rows and artifacts.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import forked
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_coach.data.buffer import make_correction_buffer
from torchrl_coach.runs.checkpoint import load_checkpoint
from torchrl_coach.runs.experiment import load_policy, validate_config
from torchrl_coach.runs.tracking import STEP_KEY, cell_name, flatten, read_scalars, unflatten
from torchrl_coach.runs.wandb_runs import WandbRun, find_wandb_runs, read_wandb_csv, read_wandb_file
from torchrl_coach.teaching.snapshots import CHECKPOINT_NAME

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["total_steps=600", "eval_interval=300", "eval_episodes=1", "progress=false"]


def wandb_env(tmp: Path) -> dict[str, str]:
    """Offline, every W&B folder (artifact staging, cache, settings) under ``tmp``."""
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    env.pop("WANDB_API_KEY", None)
    for name in ("WANDB_DIR", "WANDB_DATA_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR"):
        env[name] = str(tmp / name.lower())
    return env


def recipe(script: str, run_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "recipes" / script), f"hydra.run.dir={run_dir}"]
    proc = forked.run(
        [*cmd, *overrides],
        capture_output=True,
        text=True,
        env=wandb_env(run_dir.parent),
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def artifact_folder(artifact: dict, into: Path) -> Path:
    """An offline artifact's files, laid out as ``artifact.download()`` would."""
    into.mkdir(parents=True)
    for name, local in artifact["files"].items():
        (into / name).parent.mkdir(parents=True, exist_ok=True)
        (into / name).write_bytes(Path(local).read_bytes())
    return into


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("train") / "run"
    recipe(
        "train.py",
        run_dir,
        *SHORT,
        "logger=wandb",
        "logger.project=coach_tests",
        "logger.tags=[fig5_1,smoke]",
        "error_magnitude=0.5",
        "buffer_size=3000",
        "seed=7",
    )
    return run_dir


def test_config_group_name_and_job_type(trained):
    (run,) = find_wandb_runs(trained)
    assert run.project == "coach_tests"
    assert run.group == "plate-slide/bd_coach/e0.5_K3000_relative"
    assert run.name == f"{run.group}/seed7" and run.job_type == "train"
    assert run.tags == ["fig5_1", "smoke"]
    c = run.config
    assert c["method"] == "bd_coach" and c["env.name"] == "plate-slide"
    assert c["observation"] == "relative" and c["error_magnitude"] == 0.5
    assert c["buffer_size"] == 3000 and c["seed"] == 7 and c["total_steps"] == 600
    assert (c["teacher.alpha"], c["teacher.tau"], c["teacher.epsilon"]) == (0.9, 1.5e-5, 0.1)
    assert c["versions.torchrl_coach"] == "0.1.0" and c["versions.torchrl"].startswith("0.14")
    assert not any(k.startswith("logger.") for k in c)  # project, group, tags: run fields
    # the config columns are the recipe's config, flattened
    saved = OmegaConf.to_container(OmegaConf.load(trained / "config.yaml"))
    assert unflatten({k: v for k, v in c.items() if not k.startswith(("versions.", "job"))}) == {
        k: v for k, v in saved.items() if k != "logger"
    }


def test_one_step_axis_and_one_row_per_step(trained):
    (run,) = find_wandb_runs(trained)
    logged = {k for row in run.history for k in row if not k.startswith("_")} - {STEP_KEY}
    assert {"eval/success_rate", "eval/feedback_rate", "episode/feedback_rate"} <= logged
    # every metric is plotted against the training step
    assert run.metrics[STEP_KEY] is None
    assert {m: run.metrics.get(m) for m in logged} == {m: STEP_KEY for m in logged}
    steps = [row[STEP_KEY] for row in run.history]
    assert steps == sorted(set(steps)), "one history row per training step"
    # the rows hold exactly what the CSV logs hold at those steps
    csv_rows = read_scalars(trained)
    assert sorted(csv_rows) == steps
    for row in run.history:
        expected = {k: v for k, v in csv_rows[row[STEP_KEY]].items() if k != "eval/step"}
        assert {k: v for k, v in row.items() if k in logged} == expected
    assert {300, 600} <= set(steps)


def test_final_models_are_a_model_artifact_that_load_policy_reads(trained, tmp_path):
    (run,) = find_wandb_runs(trained)
    (art,) = [a for a in run.artifacts if a["type"] == "model"]
    assert art["name"] == "train-plate-slide-bd_coach-e0.5_K3000_relative-seed7"
    assert set(art["aliases"]) == {"latest", "step600"}
    assert art["metadata"]["method"] == "bd_coach" and art["metadata"]["step"] == 600
    folder = artifact_folder(art, tmp_path / "download")
    assert sorted(p.name for p in folder.iterdir()) == ["config.yaml", "models.pt"]
    policy, human_model, meta = load_policy(folder)
    saved_policy, saved_human_model, _ = load_policy(trained)
    for got, want in ((policy, saved_policy), (human_model, saved_human_model)):
        for (k, a), (_, b) in zip(got.state_dict().items(), want.state_dict().items()):
            assert torch.equal(a, b), k
    assert OmegaConf.load(folder / "config.yaml").seed == 7
    # recipes/evaluate.py runs on the downloaded folder
    proc = forked.run(
        [sys.executable, str(ROOT / "recipes" / "evaluate.py"), str(folder), "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout)["method"] == "bd_coach"


def test_evaluate_logs_an_eval_run_in_the_training_group(trained):
    cmd = [sys.executable, str(ROOT / "recipes" / "evaluate.py"), str(trained)]
    proc = forked.run(
        [*cmd, "--episodes", "1", "--wandb"],
        capture_output=True,
        text=True,
        env=wandb_env(trained.parent),
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    printed = json.loads(proc.stdout)
    runs = {run.job_type: run for run in find_wandb_runs(trained)}
    assert set(runs) == {"train", "eval"}
    train, evaluation = runs["train"], runs["eval"]
    assert (evaluation.group, evaluation.name) == (train.group, train.name)
    assert (evaluation.project, evaluation.tags) == (train.project, train.tags)
    assert evaluation.config["eval_episodes"] == 1 and evaluation.config["seed"] == 7
    (row,) = evaluation.history
    assert row[STEP_KEY] == 600 and row["eval/success_rate"] == printed["success_rate"]
    assert evaluation.artifacts == []


def test_plot_draws_the_same_tables_from_the_wandb_run(trained, tmp_path):
    outputs = {}
    for source, args in (("csv", [str(trained)]), ("wandb", ["--wandb", str(trained)])):
        out = tmp_path / source
        cmd = [sys.executable, str(ROOT / "recipes" / "plot.py"), *args, "--out", str(out)]
        proc = forked.run(cmd, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        outputs[source] = {
            s: out.with_name(f"{source}_{s}.csv").read_text()
            for s in ("success", "corrections", "final")
        }
    assert outputs["csv"] == outputs["wandb"]
    assert 'plate-slide,bd_coach,"e=0.5, K=3000, relative, raw oracle"' in outputs["wandb"]["final"]


def test_two_seeds_in_one_process_are_two_runs_of_one_group(tmp_path):
    run_dir = tmp_path / "vec"
    recipe("train.py", run_dir, *SHORT, "total_steps=300", "logger=wandb", "num_seeds=2")
    runs = sorted(find_wandb_runs(run_dir), key=lambda r: r.config["seed"])
    assert [r.config["seed"] for r in runs] == [0, 1]
    assert {r.group for r in runs} == {"plate-slide/bd_coach/e0.1_K15000_relative"}
    assert [r.name for r in runs] == [f"{runs[0].group}/seed{s}" for s in (0, 1)]
    assert all(r.config["num_seeds"] == 2 for r in runs)
    for seed, run in zip((0, 1), runs):
        (art,) = run.artifacts
        assert art["type"] == "model" and art["name"].endswith(f"seed{seed}")
        expected = read_scalars(run_dir / f"seed_{seed}", prefix="eval/")
        got = run.scalars("eval/")
        assert {s: r["success_rate"] for s, r in got.items()} == {
            s: r["success_rate"] for s, r in expected.items()
        }


def test_teaching_session_logs_its_corrections_buffer(tmp_path):
    run_dir = tmp_path / "teach"
    events = [{"step": 0, "type": "keydown", "key": "LEFT"}]
    events += [{"step": 20, "type": "keyup", "key": "LEFT"}]
    script = tmp_path / "script.json"
    script.write_text(json.dumps({"events": events}))
    recipe(
        "teach.py",
        run_dir,
        "realtime=false",
        "view.show_scene=false",
        "total_steps=30",
        "env.max_episode_steps=60",
        f"script={script}",
        "logger=wandb",
    )
    (run,) = find_wandb_runs(run_dir)
    assert run.job_type == "teach" and run.group == "kuka-push-box/bd_coach/e0.5_K10000"
    assert run.name == f"{run.group}/{run_dir.name}"
    kinds = {a["type"]: a for a in run.artifacts}
    assert set(kinds) == {"model", "dataset"}
    corrections = kinds["dataset"]
    assert corrections["name"] == kinds["model"]["name"] + "-corrections"
    buffer = make_correction_buffer(10000)
    buffer.loads(artifact_folder(corrections, tmp_path / "buffer"))
    payload, _ = load_checkpoint(run_dir / CHECKPOINT_NAME)
    given = payload["updater"]["counts"]["corrections"]
    assert len(buffer) == corrections["metadata"]["corrections"] == given >= 20
    assert bool((buffer[:]["feedback"][:, 0] != 0).all())  # LEFT: the first table axis
    saved = make_correction_buffer(10000)
    saved.loads(run_dir / "buffer" / payload["buffer_snapshot"])
    for key in ("observation", "action", "feedback"):
        assert torch.equal(buffer[:][key], saved[:][key]), key


def compose_train(*overrides: str):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("train", overrides=list(overrides))


def test_experiment_config_sets_project_group_and_tags():
    cfg = compose_train("+experiment=fig5_3", "logger=wandb", "method=d_coach")
    assert cfg.logger.project == "torchrl_coach_thesis"
    assert cfg.logger.group == "fig5_3/plate-slide/d_coach/e0.1_K30000_relative"
    assert list(cfg.logger.tags) == ["fig5_3"]
    cfg = compose_train("+experiment=fig5_1", "logger=wandb", "logger.project=mine")
    assert cfg.logger.project == "mine" and list(cfg.logger.tags) == ["fig5_1"]
    cfg = compose_train("logger=wandb", "logger.group=g", "logger.entity=lab", "logger.tags=[x]")
    assert (cfg.logger.group, cfg.logger.entity, list(cfg.logger.tags)) == ("g", "lab", ["x"])
    # a KUKA task's K is the thesis' 10000 (configs/env/kuka_push_box.yaml)
    assert cell_name(compose_train("env=kuka_push_box", "error_magnitude=[0.5,0.3]")) == (
        "kuka-push-box/bd_coach/e0.5-0.3_K10000"
    )


@pytest.mark.parametrize(
    "override, message",
    [
        ("logger.tags=fig5_1", "logger.tags='fig5_1': must be a list"),
        ("logger.tags=[" + "x" * 65 + "]", "at most|1 to 64 characters"),
        ("logger.group=" + "g" * 129, "at most 128 characters"),
        ("logger.project=''", "logger.project='': must be a non-empty name"),
        ("logger.offline=maybe", "logger.offline='maybe'"),
    ],
)
def test_bad_logger_settings_are_refused_before_work(override, message):
    with pytest.raises(ValueError, match=message):
        validate_config(compose_train("logger=wandb", override))


def test_flatten_and_unflatten_are_inverse():
    nested = {"method": {"name": "d_coach"}, "env": {"name": "drawer-open"}, "e": [0.1, 1.0]}
    flat = flatten(nested)
    assert flat == {"method": "d_coach", "env.name": "drawer-open", "e": [0.1, 1.0]}
    assert unflatten(flat) == nested


def test_csv_exports_of_the_wandb_interface(tmp_path):
    runs_table = tmp_path / "runs.csv"
    with runs_table.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["Name", "State", "method", "env.name", "error_magnitude", "buffer_size",
                    "observation", "seed", "eval/success_rate"])  # fmt: skip
        w.writerow(["a/seed0", "finished", "bd_coach", "plate-slide", "0.1", "15000",
                    "relative", "0", "1"])  # fmt: skip
        w.writerow(["a/seed1", "finished", "bd_coach", "plate-slide", "0.1", "15000",
                    "relative", "1", "0.8"])  # fmt: skip
    chart = tmp_path / "success.csv"
    chart.write_text(
        '"step","a/seed0 - eval/success_rate","a/seed0 - eval/success_rate__MIN",'
        '"a/seed0 - eval/success_rate__MAX","a/seed1 - eval/success_rate"\n'
        "2500,0.2,0.2,0.2,0\n5000,0.6,0.6,0.6,\n7500,1,1,1,0.8\n"
    )
    runs = read_wandb_csv(runs_table, [chart])
    assert [r.name for r in runs] == ["a/seed0", "a/seed1"]
    assert isinstance(runs[0], WandbRun)
    assert runs[0].nested_config().method.name == "bd_coach"
    assert runs[0].config["buffer_size"] == 15000 and runs[1].config["seed"] == 1
    assert {s: r["success_rate"] for s, r in runs[0].scalars("eval/").items()} == {
        2500: 0.2,
        5000: 0.6,
        7500: 1.0,
    }
    assert {s: r["success_rate"] for s, r in runs[1].scalars("eval/").items()} == {
        2500: 0.0,
        7500: 0.8,
    }
    out = tmp_path / "fig"
    cmd = [sys.executable, str(ROOT / "recipes" / "plot.py"), "--wandb-runs", str(runs_table)]
    cmd += ["--wandb-chart", str(chart), "--out", str(out)]
    proc = forked.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = list(csv.DictReader(out.with_name("fig_success.csv").open()))
    assert [(r["step"], r["mean"], r["seeds"]) for r in rows] == [
        ("2500", "0.1000", "2"),
        ("5000", "0.6000", "1"),
        ("7500", "0.9000", "2"),
    ]
    # a chart naming a run the runs table lacks is refused, naming both files
    chart.write_text('"step","b/seed0 - eval/success_rate"\n2500,1\n')
    with pytest.raises(ValueError, match="names run 'b/seed0'"):
        read_wandb_csv(runs_table, [chart])


def test_a_resumed_run_continues_its_wandb_run(tmp_path):
    run_dir = tmp_path / "run"
    overrides = [*SHORT, "total_steps=300", "logger=wandb"]
    recipe("train.py", run_dir, *overrides)
    recipe("train.py", run_dir, *overrides, "total_steps=600", f"resume={run_dir}")
    folders = sorted((run_dir / "wandb").glob("offline-run-*"))
    assert len(folders) == 2 and len({read_wandb_file(f).id for f in folders}) == 1
    (run,) = find_wandb_runs(run_dir)  # both parts, one run
    assert sorted(run.scalars("eval/")) == [300, 600]
    aliases = [set(a["aliases"]) for a in run.artifacts]  # W&B keeps them in no set order
    assert aliases == [{"latest", "step300"}, {"latest", "step600"}]
    steps = [row[STEP_KEY] for row in run.history]
    assert steps == sorted(set(steps))


def _log_file(records: list[bytes]) -> bytes:
    """A ``.wandb`` file's bytes as LevelDB's log writer lays them out (blocks of 32 KiB)."""
    import struct
    import zlib

    out = bytearray(struct.pack("<4sHB", b":W&B", 0xBEE1, 0))
    for record in records:
        rest, first = record, True
        while True:
            left = 32768 - len(out) % 32768
            if left < 7:
                out += bytes(left)  # the block's zero trailer
                continue
            chunk, rest = rest[: left - 7], rest[left - 7 :]
            kind = (1 if not rest else 2) if first else (4 if not rest else 3)
            out += struct.pack(
                "<IHB", zlib.crc32(chunk, zlib.crc32(bytes([kind]))), len(chunk), kind
            )
            out += chunk
            first = False
            if not rest:
                break
    return bytes(out)


def test_run_file_records_split_across_blocks_are_joined(tmp_path):
    from torchrl_coach.runs.wandb_runs import _log_records

    # one record in a block, one over three blocks, one that ends 3 bytes before its block's
    # end (so the next one starts the next block, after a zero trailer)
    records = [b"a" * 100, bytes(range(256)) * 300, b"b" * 21359, b"c" * 50]
    data = _log_file(records)
    assert data[3 * 32768 - 3 : 3 * 32768] == bytes(3) and len(data) == 3 * 32768 + 7 + 50
    assert _log_records(data, tmp_path / "run.wandb") == records
    # a file cut off in its last record (a run still writing) gives the complete ones
    assert _log_records(data[: len(data) - 10], tmp_path / "run.wandb") == records[:3]
    broken = bytearray(data)
    broken[7 + 7 + 5] ^= 1  # a byte of the first record's data
    with pytest.raises(ValueError, match="checksum"):
        _log_records(bytes(broken), tmp_path / "run.wandb")
    with pytest.raises(ValueError, match="not a W&B run file"):
        _log_records(b"PK\x03\x04" + data[4:], tmp_path / "run.wandb")
