"""Time per step and peak memory of many-seeds training against the number of seeds.

    python benchmarks/bench_scaling.py                          # N = 1, 4, 16, 20, 64
    python benchmarks/bench_scaling.py --seeds 1 4 --steps 100 --out /tmp/scaling

Each N and method runs in a fresh process, its phases one after the other, so
that the first phase's peak resident memory (``ru_maxrss``; with ``overlap`` the
env worker's is added) is its own. The phases are ``bench_seeds.py``'s: ``bare``
(the N envs and the teacher, random actions; measured in the first method's
process only, it does not depend on the method), ``train`` (one process) and
``overlap`` (the envs and oracles in a worker). Training starts from scratch,
where the thesis' teacher corrects most steps: the most expensive stretch of a
run. Writes ``<out>.csv`` (one row per N, method and phase) and ``<out>.png``
(ms per step and per seed-step, and peak memory, against N), and prints the
seed-steps per second of each.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import warnings

PHASES = ("bare", "train", "overlap")


def measure(n: int, phases: list[str], steps: int, method: str, overrides: list[str]) -> list:
    """Runs in the child: the phases at N seeds, one after the other; their timings, and
    the peak memory of the first (a later phase's peak would include the earlier ones)."""
    warnings.filterwarnings("ignore")
    import torch

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_seeds import bare, config, train

    rows = []
    for phase in phases:
        torch.set_num_threads(1)
        cfg = config(f"method={method}", f"num_seeds={n}", "seed=0", *overrides)
        if phase == "bare":
            seconds, _ = bare(cfg, steps)
        else:
            seconds, _ = train(cfg, steps, overlap=phase == "overlap")
        peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        peak_kb += resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # the env worker
        rows.append(
            {
                "num_seeds": n,
                "method": "" if phase == "bare" else method,
                "phase": phase,
                "steps": steps,
                "ms_per_step": 1e3 * seconds / steps,
                "ms_per_seed_step": 1e3 * seconds / (steps * n),
                "seed_steps_per_s": steps * n / seconds,
                "peak_memory_mb": peak_kb / 1024 if not rows else float("nan"),
                "load_avg": os.getloadavg()[0],
            }
        )
    return rows


def plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    lines = dict.fromkeys((r.get("method", ""), r["phase"]) for r in rows)
    for i, (method, phase) in enumerate(lines):
        sel = [r for r in rows if (r.get("method", ""), r["phase"]) == (method, phase)]
        sel.sort(key=lambda r: r["num_seeds"])
        n = [r["num_seeds"] for r in sel]
        label = f"{method}, {phase}" if method else phase
        for ax, key in zip(axes, ("ms_per_step", "ms_per_seed_step", "peak_memory_mb")):
            values = [r[key] for r in sel]
            if all(v != v for v in values):  # NaN: memory is the first phase's only
                continue
            ax.plot(n, values, marker="o", label=label, color=f"C{i}")
    titles = ("ms per step (all seeds)", "ms per seed-step", "peak memory (MB)")
    seeds = sorted({r["num_seeds"] for r in rows})
    labels, shown = [], 0.0
    for n in seeds:  # a label where it clears the last one (16 and 20 would overlap)
        labels.append(str(n) if n >= 1.5 * shown else "")
        shown = n if labels[-1] else shown
    for ax, title in zip(axes, titles):
        ax.set_xscale("log", base=2)
        ax.set_xticks(seeds, labels)
        ax.set_xlabel("seeds in one process")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[0].yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axes[0].legend(fontsize=8)
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 4, 16, 20, 64])
    parser.add_argument("--steps", type=int, default=300, help="steps per seed")
    parser.add_argument(
        "--method", nargs="+", default=["bd_coach", "d_coach"], choices=["bd_coach", "d_coach"]
    )
    parser.add_argument(
        "--phases",
        nargs="+",
        default=["train", "bare"],
        choices=PHASES,
        help="in one process per N, in this order; the first one's peak memory is measured",
    )
    parser.add_argument("--set", nargs="*", default=[], help="config overrides")
    parser.add_argument("--out", default=os.path.join("docs", "scaling"))
    parser.add_argument("--child", type=int, metavar="N", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        result = measure(args.child, args.phases, args.steps, args.method[0], args.set)
        print("RESULT " + json.dumps(result))
        return
    rows = []
    print(f"methods {args.method}, {args.steps} steps per seed, load avg {os.getloadavg()}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    for n, method in ((n, m) for n in args.seeds for m in args.method):
        phases = [p for p in args.phases if p != "bare" or method == args.method[0]]
        cmd = [sys.executable, os.path.abspath(__file__), "--child", str(n), "--phases"]
        cmd += [*phases, "--steps", str(args.steps), "--method", method]
        cmd += ["--set", *args.set]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        found = json.loads(next(x for x in out.splitlines() if x.startswith("RESULT "))[7:])
        for row in found:
            rows.append(row)
            print(
                f"N={n:3d} {row['method'] or '-':8s} {row['phase']:8s} "
                f"{row['ms_per_step']:8.2f} ms/step "
                f"{row['ms_per_seed_step']:6.3f} ms/seed-step "
                f"{row['seed_steps_per_s']:7.0f} seed-steps/s  peak {row['peak_memory_mb']:7.0f} MB"
                f"  load {row['load_avg']:.1f}",
                flush=True,
            )
        # after each N and method: a run cut short keeps what it measured
        with open(args.out + ".csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        plot(rows, args.out + ".png")
    print(f"wrote {args.out}.csv and {args.out}.png")


if __name__ == "__main__":
    main()
