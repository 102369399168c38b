"""Every Python block of README.md runs as written (extracted from the file, so the README cannot drift
from the code). A block preceded by a ``<!-- readme: no-run -->`` line is shown but not run."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
NO_RUN = "<!-- readme: no-run -->"
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```\s*$", re.MULTILINE | re.DOTALL)


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(line number, source) of each Python block of a Markdown text that is meant to run."""
    blocks = []
    for match in FENCE.finditer(text):
        if match.group(1) not in ("python", "py"):
            continue
        before = text[: match.start()].rstrip("\n").rsplit("\n", 1)[-1]
        if before.strip() == NO_RUN:
            continue
        blocks.append((text.count("\n", 0, match.start()) + 1, match.group(2)))
    return blocks


def test_block_extraction_finds_marked_and_unmarked_blocks():
    text = (
        "intro\n```python\nx = 1\n```\n\n" + NO_RUN + "\n```python\nraise SystemExit(1)\n```\n"
        "```bash\nls\n```\n```py\ny = 2\n```\n"
    )
    assert python_blocks(text) == [(2, "x = 1\n"), (13, "y = 2\n")]


BLOCKS = python_blocks(README.read_text(encoding="utf-8"))


def test_readme_has_python_blocks():
    assert BLOCKS, "README.md has no Python block to run"


@pytest.mark.slow
@pytest.mark.parametrize("line, source", BLOCKS, ids=[f"README.md:{line}" for line, _ in BLOCKS])
def test_readme_block_runs(line: int, source: str, tmp_path):
    """Run the block in a fresh interpreter, in an empty working directory (files it writes land there)."""
    script = tmp_path / f"readme_block_{line}.py"
    script.write_text(source, encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False
    )
    assert proc.returncode == 0, f"README.md block at line {line} failed:\n{proc.stdout}\n{proc.stderr[-4000:]}"
