"""The README's Python example runs as written (docs that drift from the code are bugs)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_examples_run(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README.md has no python example"
    for block in blocks:
        exec(compile(block, str(README), "exec"), {})
    assert "CSR" in capsys.readouterr().out


def test_readme_shows_exactly_the_two_commands_ci_runs():
    text = README.read_text()
    commands = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    assert len(commands) == 2, "the README shows one install-and-run command and one test command"
    ci = (README.parent / ".ci" / "run").read_text()
    install = re.search(r"pip install [^&\n]+", commands[0]).group(0).strip()
    assert install in ci, f"CI must install as the README does: {install!r}"
    assert commands[1].strip() in ci, "CI must run the README's test command"
