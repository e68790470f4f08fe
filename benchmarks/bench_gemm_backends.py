"""The networks' matrix products through the CPU back-ends this torch build and numpy offer.

    python benchmarks/bench_gemm_backends.py --repeats 5

Each product of one update of the thesis' networks on a mini-batch of 20 (forward
``x @ W.T + b`` of every layer, and the backward's ``grad @ W`` and ``grad.T @ x`` of
the human model's (512, 512) layer) is timed, one back-end after the other in each
repetition, on one thread:

* ``mkl``: ``torch.nn.functional.linear`` / ``torch.mm``, what the recipes run (torch's
  CPU wheels multiply float32 with MKL);
* ``onednn``: the same product through oneDNN (``torch.ops.mkldnn._linear_pointwise``,
  the op torch.compile's CPU back-end uses for a linear layer), weights not prepacked;
* ``numpy``: numpy's own BLAS (OpenBLAS in its wheels) on the same arrays.

Prints microseconds per product, GFLOP/s, and each back-end's time over MKL's, median and
range over the repetitions, with the largest difference of each result from MKL's (all
float32, so differences of a few 1e-5 are rounding: the summation orders differ).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

# numpy's BLAS reads its thread count when it starts: one thread, as torch's
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

# (rows, in, out) of y = x @ W.T + b: the policy (6 -> 256 -> 128 -> 4) and the human model
# (10 -> 512 -> 512 -> 4) on a mini-batch of 20
LINEAR = [(20, 6, 256), (20, 256, 128), (20, 128, 4), (20, 10, 512), (20, 512, 512), (20, 512, 4)]


def per_call(f: Callable[[], object], seconds: float) -> float:
    for _ in range(10):
        f()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        f()
        n += 1
    return (time.perf_counter() - start) / n


def cases() -> list[tuple[str, int, dict[str, Callable[[], object]], dict[str, float]]]:
    out = []
    for rows, n_in, n_out in LINEAR:
        x, w, b = torch.randn(rows, n_in), torch.randn(n_out, n_in), torch.randn(n_out)
        xn, wtn, bn = x.numpy(), w.t().contiguous().numpy(), b.numpy()
        fns = {
            "mkl": lambda x=x, w=w, b=b: torch.nn.functional.linear(x, w, b),
            "onednn": lambda x=x, w=w, b=b: torch.ops.mkldnn._linear_pointwise(
                x, w, b, "none", [], ""
            ),
            "numpy": lambda xn=xn, wtn=wtn, bn=bn: xn @ wtn + bn,
        }
        out.append((f"linear {rows}x{n_in} -> {n_out}", 2 * rows * n_in * n_out, fns, {}))
    # the (512, 512) layer's backward: grad_input = grad @ W, grad_weight = grad.T @ x
    grad, w, x = torch.randn(20, 512), torch.randn(512, 512), torch.randn(20, 512)
    gn, wn, xn = grad.numpy(), w.numpy(), x.numpy()
    for name, fns in (
        (
            "grad_input 20x512 @ 512x512",
            {
                "mkl": lambda: grad @ w,
                "onednn": lambda: torch.ops.mkldnn._linear_pointwise(
                    grad, w.t(), None, "none", [], ""
                ),
                "numpy": lambda: gn @ wn,
            },
        ),
        (
            "grad_weight 512x20 @ 20x512",
            {
                "mkl": lambda: grad.t() @ x,
                "onednn": lambda: torch.ops.mkldnn._linear_pointwise(
                    grad.t(), x.t(), None, "none", [], ""
                ),
                "numpy": lambda: gn.T @ xn,
            },
        ),
    ):
        out.append((name, 2 * 20 * 512 * 512, fns, {}))
    for _, _, fns, errors in out:
        want = fns["mkl"]()
        for key, f in fns.items():
            got = torch.as_tensor(np.asarray(f()))
            errors[key] = float((got - want).abs().max())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=0.5, help="per product and back-end")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(
        f"cores: {os.cpu_count()} | torch {torch.__version__}, 1 thread | numpy {np.__version__}"
        f" | load avg: {' '.join(f'{v:.1f}' for v in os.getloadavg())}"
    )
    table = cases()
    times: dict[tuple[str, str], list[float]] = {}
    for _ in range(args.repeats):
        for name, _, fns, _ in table:
            for key, f in fns.items():
                times.setdefault((name, key), []).append(per_call(f, args.seconds))
    print(
        f"\nmedian [min-max] of {args.repeats} repetitions; ratio: time over MKL's, per repetition"
    )
    print("| product | back-end | us | GFLOP/s | / mkl | max diff from mkl |")
    print("|---|---|---|---|---|---|")
    for name, flops, fns, errors in table:
        base = times[(name, "mkl")]
        for key in fns:
            t = times[(name, key)]
            ratios = [a / b for a, b in zip(t, base)]
            print(
                f"| {name} | {key} | {statistics.median(t) * 1e6:.0f} "
                f"[{min(t) * 1e6:.0f}-{max(t) * 1e6:.0f}] | {flops / statistics.median(t) / 1e9:.1f} | "
                f"{statistics.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}] | "
                f"{errors[key]:.1e} |"
            )
    print(f"\nload avg now: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
