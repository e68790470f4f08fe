"""One table and one figure of single KUKA training runs that differ in their teacher's settings.

    python benchmarks/kuka_teacher_runs.py <run folder> ... --out results/kuka/person_teacher

Writes ``<out>.csv`` (per run and evaluation: the run's teacher and method settings, success
rate, cumulative corrections, feedback rate since the previous evaluation) and ``<out>.png``
(success and corrections against the time step). ``recipes/compare.py`` groups runs by task,
method, e and K, and so would pool runs whose teachers differ.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from torchrl_coach.runs.tracking import read_scalars  # noqa: E402


def describe(cfg) -> str:
    """``"person, e=0.5, hold 6, release 0.1, ..."``: what sets the run apart."""
    t = cfg.teacher
    kwargs = cfg.env.get("env_kwargs") or {}
    scaled = "scaled obs" if kwargs.get("observation_norm", False) else "obs in metres"
    parts = [f"{cfg.method.name}", f"e={cfg.error_magnitude}", scaled]
    if t.kind == "person":
        parts += [
            f"onset {t.onset_threshold}",
            f"release {t.release_threshold}",
            f"hold {t.min_hold_steps}",
            f"alpha {t.alpha}",
            f"max_action {t.get('max_action', 1.0)}",
        ]
    else:
        parts += [f"simulated, epsilon {t.epsilon}"]
    return ", ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows = []
    fig, (ax_s, ax_c) = plt.subplots(1, 2, figsize=(11, 4))
    for run in args.runs:
        cfg = OmegaConf.load(run / "config.yaml")
        label = f"{run.name}: {describe(cfg)}"
        evals = read_scalars(run, prefix="eval/")
        steps = sorted(evals)
        for step in steps:
            row = evals[step]
            rows.append(
                {
                    "run": run.name,
                    "task": cfg.env.name,
                    "setting": describe(cfg),
                    "step": step,
                    "success_rate": row["success_rate"],
                    "cumulative_corrections": row["cumulative_corrections"],
                    "feedback_rate": row["feedback_rate"],
                }
            )
        ax_s.plot(steps, [evals[s]["success_rate"] for s in steps], marker="o", label=label)
        ax_c.plot(steps, [evals[s]["cumulative_corrections"] for s in steps], label=run.name)
    ax_s.set(xlabel="time step", ylabel="evaluation success rate", ylim=(-0.05, 1.05))
    ax_c.set(xlabel="time step", ylabel="cumulative corrections")
    ax_s.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out.with_suffix(".png"), dpi=120)
    with open(args.out.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
