"""tests/forked.py: a command run in a fork answers as the same command run by subprocess."""

import os
import subprocess
import sys

import forked
import pytest

SCRIPT = """
import os, sys
print("argv", sys.argv[1:])
print("env", os.environ.get("FORKED_TEST_VALUE"))
print("stderr line", file=sys.stderr)
if "--fail" in sys.argv:
    raise RuntimeError("failed on purpose")
sys.exit(int(sys.argv[1]))
"""


@pytest.mark.parametrize("args", [["0"], ["3"], ["0", "--fail"]])
def test_a_forked_command_answers_as_a_subprocess(tmp_path, args):
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    cmd = [sys.executable, str(script), *args]
    env = {**os.environ, "FORKED_TEST_VALUE": "seven"}
    if not forked.can_fork(env):
        pytest.skip("this process cannot fork safely (a library's threads are running)")
    got = forked.run(cmd, env=env, timeout=60)
    want = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert got.returncode == want.returncode
    assert got.stdout == want.stdout
    if "--fail" in args:  # both print the traceback, ending with the error
        assert got.stderr.strip().endswith("RuntimeError: failed on purpose")
        assert want.stderr.strip().endswith("RuntimeError: failed on purpose")
    else:
        assert got.stderr == want.stderr == "stderr line\n"
    assert os.environ.get("FORKED_TEST_VALUE") is None  # this process' environment is untouched


def test_commands_that_need_a_fresh_interpreter_get_one():
    # interpreter options cannot apply to an interpreter that already runs
    assert forked._target([sys.executable, "-W", "default", "x.py"]) is None
    assert forked._target([sys.executable, "x.py", "a"]) == ("path", "x.py", ["a"])
    assert forked._target([sys.executable, "-m", "pkg.mod", "a"]) == ("module", "pkg.mod", ["a"])
    assert not forked.can_fork({**os.environ, "MUJOCO_GL": "a back-end read at import"})
