"""Every script under ``benchmarks/`` still imports and parses its command line.

The README names the benchmark behind each measured route, dropped ones included, so a
refactoring that breaks a benchmark's imports (a moved or renamed library function) must
fail here. The scripts' ``--help`` runs in one child process: some scripts set environment
variables or thread counts when they are imported, which must not leak into this process.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

CHILD = r"""
import contextlib, importlib.util, io, json, sys, traceback
from pathlib import Path

folder = Path(sys.argv[1])
sys.path.insert(0, str(folder))
report = {}
for path in sorted(folder.glob("*.py")):
    name = path.stem
    try:
        spec = importlib.util.spec_from_file_location(f"_bench_{name}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        if not (module.__doc__ or "").strip():
            report[name] = "no module docstring"
            continue
        if "ArgumentParser" not in path.read_text():
            report[name] = "imported"  # takes no options
            continue
        sys.argv = [str(path), "--help"]
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            try:
                module.main()
                report[name] = "--help did not exit"
            except SystemExit as exit:
                report[name] = "help" if exit.code in (0, None) and "usage" in out.getvalue() else (
                    f"--help exited with {exit.code!r}"
                )
    except BaseException:
        report[name] = traceback.format_exc(limit=3)
print("REPORT " + json.dumps(report))
"""


def test_every_benchmark_imports_and_parses_its_options():
    scripts = sorted(p.stem for p in BENCHMARKS.glob("*.py"))
    assert len(scripts) >= 20
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(BENCHMARKS)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    line = next((x for x in done.stdout.splitlines() if x.startswith("REPORT ")), None)
    assert line is not None, done.stderr[-3000:]
    report = json.loads(line[len("REPORT ") :])
    assert sorted(report) == scripts
    broken = {name: why for name, why in report.items() if why not in ("help", "imported")}
    assert not broken, broken
