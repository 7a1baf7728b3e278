"""The README's API example runs as written."""

import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_readme_example_runs(capsys):
    text = open(os.path.join(ROOT, "README.md")).read()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README has no python example"
    exec(compile(blocks[0], "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "(10000, 2)" in out and "(4096, 2)" in out


def test_readme_real_loop_example_runs(capsys):
    text = open(os.path.join(ROOT, "README.md")).read()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 2, "README has no real-loop example"
    exec(compile(blocks[1], "README.md", "exec"), {})
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("(64,)") and lines[-2] in ("True", "False")
