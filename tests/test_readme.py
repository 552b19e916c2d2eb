"""Every fenced ```python and ```bash block of README.md runs as written.

How the blocks run
------------------
* A Python block runs on its own, as a user would run it after copying it into a file: a fresh
  ``python`` process in a fresh temporary directory, with nothing imported beforehand.
* The shell blocks run in README order, all in one temporary directory, as a user following the
  README would type them (``seqpgm market evaluate --run runs/darnn`` needs the run that the
  block before it trained). Running one block alone runs the shell blocks before it first.
* ``seqpgm`` and ``python`` in a block are this checkout's (``sys.executable -m seqpgm``, with
  ``src/`` first on ``PYTHONPATH``), never an installed copy.

Markers
-------
A README block may be preceded by HTML comments, which GitHub does not render, saying how the
test treats it (one per line, directly above the fence):

``<!-- readme-test: skip REASON -->``
    The block is not run; REASON (required) says why, e.g. ``(long: creates .venv)`` or
    ``(needs a Ray cluster)``.
``<!-- readme-test: replace "OLD" "NEW" -->``
    The test runs the block with every OLD replaced by NEW, for the thesis-sized numbers of a
    block (``--steps 1000000``) that would take hours; OLD must occur in the block, so a marker
    cannot outlive the text it shortens.
``<!-- readme-test: slow -->``
    The block takes more than about a minute here even so: it runs only with ``pytest -m slow``
    (the default run stays fast).

Anything else after ``readme-test:`` is an error of the README, reported by the test.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
LANGUAGES = ("python", "bash")
MARKER = re.compile(r"<!--\s*readme-test:\s*(?P<body>.*?)\s*-->")
TIMEOUT_S = 1800


@dataclass
class Block:
    """One fenced block of the README and what its markers say."""

    language: str
    code: str
    line: int  # of the opening fence, 1-based
    skip: str | None = None
    slow: bool = False
    replacements: list[tuple[str, str]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return f"{self.language}-line{self.line}"

    def runnable_code(self) -> str:
        """The code with the markers' replacements made (each must match)."""
        code = self.code
        for old, new in self.replacements:
            if old not in code:
                raise AssertionError(f"README line {self.line}: replace {old!r} matches nothing")
            code = code.replace(old, new)
        return code


def _apply_marker(block: Block, body: str, line: int) -> None:
    command, _, rest = body.partition(" ")
    if command == "skip" and rest.strip():
        block.skip = rest.strip()  # free text: not split, apostrophes and all
        return
    words = shlex.split(body)
    if words == ["slow"]:
        block.slow = True
    elif words and words[0] == "replace" and len(words) == 3:
        block.replacements.append((words[1], words[2]))
    else:
        raise AssertionError(f"README line {line}: unknown readme-test marker {body!r}")


def parse_blocks(text: str) -> list[Block]:
    """The fenced python and bash blocks of ``text`` (Markdown), with their markers."""
    lines = text.splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        fence = re.fullmatch(r"```(\w*)\s*", lines[i])
        if fence is None:
            i += 1
            continue
        end = next((j for j in range(i + 1, len(lines)) if lines[j].startswith("```")), None)
        assert end is not None, f"README line {i + 1}: a fence that never closes"
        if fence.group(1) in LANGUAGES:
            block = Block(fence.group(1), "\n".join(lines[i + 1 : end]) + "\n", i + 1)
            k = i - 1
            while k >= 0 and (marker := MARKER.fullmatch(lines[k].strip())) is not None:
                _apply_marker(block, marker.group("body"), k + 1)
                k -= 1
            blocks.append(block)
        elif MARKER.fullmatch(lines[i - 1].strip()) if i else False:
            raise AssertionError(f"README line {i}: a readme-test marker on a non-runnable block")
        i = end + 1
    return blocks


BLOCKS = parse_blocks(README.read_text(encoding="utf-8"))
SHELL_BLOCKS = [block for block in BLOCKS if block.language == "bash"]


def _environment(bin_dir: Path) -> dict[str, str]:
    """This checkout's seqpgm and python first, one torch thread, no display."""
    bin_dir.mkdir(parents=True, exist_ok=True)
    for name, command in (("seqpgm", "-m seqpgm"), ("python", "")):
        script = bin_dir / name
        script.write_text(f'#!/bin/sh\nexec {shlex.quote(sys.executable)} {command} "$@"\n')
        script.chmod(0o755)
    env = dict(os.environ)
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    source = str(ROOT / "src")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (source, env.get("PYTHONPATH")) if p)
    env["MPLBACKEND"] = "Agg"
    # the suite shares its cores with other runs: one thread per process, as the CLI's default
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _run(block: Block, cwd: Path, env: dict[str, str]) -> None:
    code = block.runnable_code()
    if block.language == "python":
        argv = [sys.executable, "-c", code]
    else:
        argv = ["bash", "-euo", "pipefail", "-c", code]
    proc = subprocess.run(
        argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S, check=False
    )
    assert proc.returncode == 0, (
        f"README block at line {block.line} failed (exit {proc.returncode}):\n{code}\n"
        f"--- stdout ---\n{proc.stdout[-4000:]}\n--- stderr ---\n{proc.stderr[-4000:]}"
    )


class ShellSession:
    """One directory in which the shell blocks run in README order, each at most once."""

    def __init__(self, root: Path) -> None:
        self.cwd = root / "work"
        self.cwd.mkdir()
        self.env = _environment(root / "bin")
        self.done = 0

    def run_through(self, block: Block) -> None:
        index = SHELL_BLOCKS.index(block)
        for earlier in SHELL_BLOCKS[self.done : index + 1]:
            # a fast block never waits for a slow one: one that needs it is slow itself
            if earlier.skip is None and (block.slow or not earlier.slow):
                _run(earlier, self.cwd, self.env)
            self.done += 1


@pytest.fixture(scope="module")
def shell_session(tmp_path_factory: pytest.TempPathFactory) -> ShellSession:
    return ShellSession(tmp_path_factory.mktemp("readme-shell"))


def _params(language: str) -> list:
    params = []
    for block in BLOCKS:
        if block.language != language:
            continue
        marks = [pytest.mark.slow] if block.slow else []
        if block.skip is not None:
            marks.append(pytest.mark.skip(reason=f"README: {block.skip}"))
        params.append(pytest.param(block, id=block.name, marks=marks))
    return params


@pytest.mark.parametrize("block", _params("python"))
def test_python_block_runs_on_its_own(block: Block, tmp_path: Path) -> None:
    _run(block, tmp_path, _environment(tmp_path / ".bin"))


@pytest.mark.parametrize("block", _params("bash"))
def test_shell_block_runs(block: Block, shell_session: ShellSession) -> None:
    shell_session.run_through(block)


def test_markers_are_read_and_cannot_outlive_their_text() -> None:
    text = (
        "<!-- readme-test: skip (needs a cluster's head) -->\n```bash\nray up\n```\n"
        '<!-- readme-test: replace "--steps 1000000" "--steps 8" -->\n'
        "<!-- readme-test: slow -->\n```bash\nseqpgm rl train --steps 1000000\n```\n"
        "```text\nnot run\n```\n"
    )
    skipped, shortened = parse_blocks(text)
    assert skipped.skip == "(needs a cluster's head)" and skipped.line == 2
    assert shortened.slow and shortened.runnable_code() == "seqpgm rl train --steps 8\n"
    stale = parse_blocks(text.replace("train --steps 1000000", "train --steps 5"))[1]
    with pytest.raises(AssertionError, match="matches nothing"):
        stale.runnable_code()
    with pytest.raises(AssertionError, match="unknown readme-test marker"):
        parse_blocks("<!-- readme-test: skipp long -->\n```python\npass\n```\n")
