"""The README's Python example runs as written and every doc link resolves in a clone (docs that drift are bugs)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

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


DOCS = [README, *sorted((README.parent / "docs").rglob("*.md"))]
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)|<(?:img|a|source)\b[^>]*?(?:src|href)=\"([^\"]+)\"")


def relative_links(text: str) -> list[str]:
    """Every relative link target of a markdown text (inline links, images, HTML src/href), code blocks skipped."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    targets = [a or b for a, b in _LINK.findall(text)]
    return [t for t in targets if not re.match(r"[A-Za-z][A-Za-z0-9+.-]*:", t) and not t.startswith("#")]


def test_relative_links_finds_every_kind_of_link():
    text = '[a](x.md) ![b](img/y.png "t") <img src="z.gif"> [c](https://e.org) [d](#top) `[e](no.md)`\n```\n[f](no.md)\n```'
    assert relative_links(text) == ["x.md", "img/y.png", "z.gif"]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(README.parent)))
def test_every_relative_link_resolves_inside_a_clone(doc):
    root = README.parent.resolve()
    broken = []
    for target in relative_links(doc.read_text()):
        path = (doc.parent / target.split("#")[0]).resolve()
        if root != path and root not in path.parents:
            broken.append(f"{target} (outside the repository)")
        elif not path.exists():
            broken.append(f"{target} (missing)")
        elif (
            subprocess.run(
                ["git", "-C", str(root), "ls-files", "--error-unmatch", str(path)], capture_output=True
            ).returncode
            and not path.is_dir()
        ):
            broken.append(f"{target} (not tracked by git, so not in a clone)")
    assert not broken, f"{doc.name}: {broken}"
    assert "../shared" not in doc.read_text(), f"{doc.name} points at ../shared/, which a clone does not have"


def test_every_test_docs_reliability_names_exists():
    text = (README.parent / "docs" / "reliability.md").read_text()
    named = set(re.findall(r"(tests/[a-z_0-9]+\.py)::([A-Za-z_0-9]+)\b(?!\*)", text))
    assert len(named) > 50
    missing = [
        f"{path}::{name}"
        for path, name in sorted(named)
        if not re.search(rf"^\s*(async )?def {name}\(", (README.parent / path).read_text(), flags=re.M)
    ]
    assert not missing, f"docs/reliability.md names tests that do not exist: {missing}"
