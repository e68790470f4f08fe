"""The README's own example runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python example"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    updater, teacher = namespace["updater"], namespace["teacher"]
    assert updater.t == 200
    assert updater.counts["corrections"] == len(updater.buffer) > 0
    assert teacher.steps_seen == 200
    assert "feedback rate" in capsys.readouterr().out


def test_ci_runs_the_readme_test_command():
    ci = (README.parent / ".ci" / "run").read_text()
    assert "ci-test:begin" in ci and "torch==2.13.0" in ci
    block = README.read_text().split("<!-- ci-test:begin -->")[1].split("<!-- ci-test:end -->")[0]
    assert "pytest" in block and "torch==2.13.0" in block
