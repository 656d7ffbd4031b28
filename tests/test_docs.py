"""Every Python example in the README and docs/ runs, and the README's commands are the
ones CI runs."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def python_blocks(path):
    return re.findall(r"```python\n(.*?)```", path.read_text(encoding="utf-8"), flags=re.S)


@pytest.mark.parametrize("path", [p for p in DOCS if python_blocks(p)], ids=lambda p: p.name)
def test_examples_run(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # examples may write files
    namespace: dict = {"__name__": "__doc_example__"}
    for block in python_blocks(path):  # blocks of one file build on each other
        exec(compile(block, f"{path.name} example", "exec"), namespace)


def test_there_are_examples():
    assert sum(len(python_blocks(p)) for p in DOCS) >= 4


def test_readme_test_command_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "bash tests/run_all.sh" in readme and "bash tests/run_all.sh" in ci
