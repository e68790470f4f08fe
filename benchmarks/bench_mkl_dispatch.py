"""The update floor with MKL's generic and its Intel-tuned kernels, on a non-Intel CPU.

    python benchmarks/bench_mkl_dispatch.py --repeats 3

torch's CPU wheel does its float matrix products in MKL. MKL picks its kernels by CPU
vendor: on an AMD CPU it takes a generic path for the small products of these
networks (mini-batches of 20 rows), even where the CPU has the instruction set of
the tuned path. MKL reads the vendor from one internal function,
``mkl_serv_intel_cpu_true``; a shared library that defines it to return 1, loaded
first with ``LD_PRELOAD``, makes MKL take the tuned path. The MKL settings tried here
(``MKL_ENABLE_INSTRUCTIONS=AVX2``, ``MKL_CBWR=AVX2`` or ``AVX512``, one run each) gave no
consistent gain, so this script builds that library with the system C compiler.

Each repetition runs ``bench_update_floor.py --repeats 1`` twice as fresh
processes, one after the other: with MKL's own choice and with the override. It
prints each phase's ms per step of the N runs, the ratio of the two, and whether
a fixed product gives the same bits both ways (the kernels sum in another order, so
a training with the override is not bit-equal to one without: compare such runs
within float tolerance only).

To train with the override, build the library into a folder of your choice and
start the recipe with it loaded first:

    python benchmarks/bench_mkl_dispatch.py --build ~/.local/lib
    LD_PRELOAD=~/.local/lib/libmkl_vendor.so python recipes/train.py num_seeds=16

It only changes which of MKL's kernels run; on an Intel CPU it changes nothing.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHIM = "int mkl_serv_intel_cpu_true(void) { return 1; }\n"
PHASES = ("bare", "human model", "policy", "single", "D-COACH batch")
# A fixed product whose bits show whether the kernels differ.
PRODUCT = (
    "import hashlib, torch; torch.manual_seed(0); torch.set_num_threads(1); "
    "a = torch.randn(20, 512); w = torch.randn(16, 512, 512); "
    "y = torch.bmm(a.expand(16, 20, 512), w); "
    "print(hashlib.sha256(y.numpy().tobytes()).hexdigest()[:16])"
)


def cpu_vendor() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("vendor_id"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def build_shim(folder: Path) -> Path:
    compiler = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if compiler is None:
        sys.exit("No C compiler found (cc, gcc or clang): it is needed to build the override.")
    source, library = folder / "mkl_vendor.c", folder / "libmkl_vendor.so"
    source.write_text(SHIM)
    subprocess.run([compiler, "-shared", "-fPIC", "-O2", "-o", library, source], check=True)
    return library


def run(args: list[str], preload: Path | None) -> str:
    env = dict(os.environ)
    if preload is not None:
        env["LD_PRELOAD"] = str(preload)
    done = subprocess.run(args, env=env, capture_output=True, text=True, cwd=HERE)
    if done.returncode:
        sys.exit(f"{' '.join(map(str, args))} failed:\n{done.stderr[-2000:]}")
    return done.stdout


def floor_phases(output: str) -> dict[str, float]:
    """ms per step of each phase, from ``bench_update_floor.py``'s repetition line."""
    line = next(x for x in output.splitlines() if x.startswith("rep 1:"))
    found = dict(re.findall(r"([A-Za-z][A-Za-z\- ]*?)\s+([\d.]+) ms", line.split(":", 1)[1]))
    return {k: float(found[k]) for k in PHASES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument(
        "--build", type=Path, metavar="FOLDER", help="only build libmkl_vendor.so into FOLDER"
    )
    args = parser.parse_args()
    if args.build is not None:
        args.build.mkdir(parents=True, exist_ok=True)
        print(build_shim(args.build.resolve()))
        return
    import torch

    if "BLAS_INFO=mkl" not in torch.__config__.show():
        sys.exit("This torch does not use MKL for its products: nothing to compare.")
    print(f"CPU vendor: {cpu_vendor()} | torch {torch.__version__} | N={args.seeds}", flush=True)
    floor = [sys.executable, "bench_update_floor.py", "--seeds", str(args.seeds)]
    floor += ["--repeats", "1", "--calls", str(args.calls)]
    with tempfile.TemporaryDirectory() as tmp:
        shim = build_shim(Path(tmp))
        same_bits = run([sys.executable, "-c", PRODUCT], None) == run(
            [sys.executable, "-c", PRODUCT], shim
        )
        results: dict[str, list[dict[str, float]]] = {"generic": [], "override": []}
        for rep in range(args.repeats):
            for name, preload in (("generic", None), ("override", shim)):
                phases = floor_phases(run(floor, preload))
                results[name].append(phases)
                cells = "  ".join(f"{k} {v:6.2f}" for k, v in phases.items())
                print(f"rep {rep + 1} {name:8s} ms/step: {cells}", flush=True)

    def updates(p: dict[str, float]) -> float:
        return p["human model"] + p["policy"] + p["single"]

    print("\nmedian [min-max] over the repetitions, ms per step of the N runs:")
    print("| phase | MKL's choice | override | choice / override |")
    print("|---|---|---|---|")
    for k in (*PHASES, "BD-COACH updates"):
        pick = updates if k == "BD-COACH updates" else (lambda p, k=k: p[k])
        gen = [pick(p) for p in results["generic"]]
        over = [pick(p) for p in results["override"]]
        ratios = [g / o for g, o in zip(gen, over)]
        print(
            f"| {k} | {statistics.median(gen):.2f} [{min(gen):.2f}-{max(gen):.2f}] "
            f"| {statistics.median(over):.2f} [{min(over):.2f}-{max(over):.2f}] "
            f"| {statistics.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}] |"
        )
    for name, phases in results.items():
        floors = [updates(p) / p["bare"] for p in phases]
        print(
            f"BD-COACH corrected step's updates / bare step, {name}: "
            f"{statistics.median(floors):.2f} [{min(floors):.2f}-{max(floors):.2f}]"
        )
    print(f"a fixed product gives the same bits both ways: {same_bits}")


if __name__ == "__main__":
    main()
