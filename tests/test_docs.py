"""Every Python block of README.md and docs/ runs, and every docstring example of calt_env
does, so that the documentation cannot drift from the code.

Blocks of one file run in order in one namespace (a later block may use an earlier one's
names), in a temporary folder. A block that is not meant to run (too slow, or needing a
trained run) is marked by the line `<!-- docs-test: skip (reason) -->` right above its fence;
test_skipped_blocks_are_few lists them. Only ```python blocks run; ```bash blocks do not.
"""

from __future__ import annotations

import doctest
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
SKIP = re.compile(r"<!-- docs-test: skip \((.+)\) -->")
FENCE = re.compile(r"^```python[^\n]*\n(.*?)^```", re.S | re.M)


def python_blocks(path: Path) -> list[tuple[int, str, str | None]]:
    """(line, code, skip reason or None) of each ```python block of a markdown file."""
    text = path.read_text()
    blocks = []
    for match in FENCE.finditer(text):
        before = text[: match.start()].rstrip("\n").rsplit("\n", 1)[-1]
        skip = SKIP.fullmatch(before.strip())
        line = text[: match.start()].count("\n") + 1
        blocks.append((line, match.group(1), skip.group(1) if skip else None))
    return blocks


FILES = [p for p in DOCS if python_blocks(p)]


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(ROOT)) for p in FILES])
def test_python_blocks_run(path, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__docs__"}
    for line, code, skip in python_blocks(path):
        if skip:
            continue
        try:
            exec(compile(code, f"{path.name}:{line}", "exec"), namespace)
        except Exception as exc:
            raise AssertionError(
                f"{path.relative_to(ROOT)}, block at line {line}: {exc!r}"
            ) from exc


def test_readme_has_blocks_and_skipped_blocks_are_few():
    assert len(python_blocks(ROOT / "README.md")) >= 4
    skipped = [
        (str(p.relative_to(ROOT)), line, reason)
        for p in DOCS
        for line, _, reason in python_blocks(p)
        if reason
    ]
    # a new skip must be added here on purpose
    assert [(path, reason.split(",")[0]) for path, _, reason in skipped] == [
        ("docs/training.md", "needs Ray"),
        ("docs/training.md", "needs BenchMARL"),
    ]


def test_a_broken_block_fails(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("text\n```python\nraise RuntimeError('drift')\n```\n")
    ((line, code, skip),) = python_blocks(doc)
    assert line == 2 and skip is None
    with pytest.raises(RuntimeError, match="drift"):
        exec(code, {})


MODULES = ["calt_env", "calt_env.scenarios"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_no_links_outside_the_repository():
    for path in DOCS:
        assert "../shared" not in path.read_text(), path
