"""Trying a recipe of docs/architecture.md as written: its code blocks applied to a copy of the source.

A recipe is a section of docs/architecture.md headed ``### How to add <thing>``. Each fenced block whose info
string is ``python <file>`` is added to that file of the copy (made if absent); ``python <file> before <text>``
puts it above the first line of the file that starts with ``<text>`` (leading spaces ignored), indented like
that line. Nothing else of the section is applied, so a recipe that needs an edit it does not show fails here.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "architecture.md"
PACKAGES = ("harness", "controller", "plant_sim", "fr3_bridge")
_FENCE = re.compile(r"^```python (\S+)(?: before ([^\n]+))?\n(.*?)^```\n", re.M | re.S)


@dataclass(frozen=True)
class Block:
    file: str
    before: str | None
    code: str


def recipe(title: str) -> list[Block]:
    """The code blocks of the section ``### How to add <title>``, in order."""
    blocks = [Block(f, b.strip() if b else None, code) for f, b, code in _FENCE.findall(section(title))]
    if not blocks:
        raise AssertionError(f"the recipe '{title}' has no ```python <file> blocks")
    return blocks


def section(title: str) -> str:
    """The text of the section ``### How to add <title>``, up to the next heading outside a code block."""
    lines: list[str] | None = None
    fenced = False
    for line in DOC.read_text().splitlines(keepends=True):
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and re.match(r"#{1,3} ", line):  # a heading (a line of code may start with # too)
            if lines is not None:
                break
            if line.rstrip("\n") == f"### How to add {title}":
                lines = []
                continue
        if lines is not None:
            lines.append(line)
    if lines is None:
        raise AssertionError(f"docs/architecture.md has no section '### How to add {title}'")
    return "".join(lines)


def source_copy(dest: Path) -> Path:
    """The project's packages copied under ``dest`` (caches left out); returns ``dest``."""
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dest / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def apply(root: Path, blocks: list[Block]) -> list[Path]:
    """Each block added to its file under ``root``; the files touched."""
    touched = []
    for b in blocks:
        path = root / b.file
        path.parent.mkdir(parents=True, exist_ok=True)
        text = path.read_text() if path.exists() else ""
        if b.before is None:
            text = text + ("" if not text or text.endswith("\n") else "\n") + "\n" + b.code
        else:
            lines = text.splitlines(keepends=True)
            at = next((i for i, line in enumerate(lines) if line.lstrip().startswith(b.before)), None)
            if at is None:
                raise AssertionError(f"{b.file} has no line starting with {b.before!r} for the recipe's block")
            indent = lines[at][: len(lines[at]) - len(lines[at].lstrip())]
            code = "".join(indent + line if line.strip() else line for line in b.code.splitlines(keepends=True))
            lines.insert(at, code)
            text = "".join(lines)
        path.write_text(text)
        touched.append(path)
    return touched


def env_for(root: Path) -> dict[str, str]:
    """The environment of a process that imports the copy before the installed project."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def run_in(root: Path, code: str, *, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -c code`` with the copy first on the path."""
    return subprocess.run([sys.executable, "-c", code], cwd=cwd or root, env=env_for(root), capture_output=True,
                          text=True, timeout=timeout)
