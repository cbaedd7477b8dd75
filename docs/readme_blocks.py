"""Generated blocks of README.md: the one place that finds and replaces them.

A block sits between ``<!-- NAME: begin -->`` and ``<!-- NAME: end -->``. The generators
beside this file (``formation_table.py``, ``paper_tables.py``) write theirs with
``--write``; the tests read them back and compare (``load`` imports a generator).
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}: begin -->", f"<!-- {name}: end -->"


def block(text: str, name: str) -> str | None:
    """What README ``text`` holds between ``name``'s markers, None if it has none."""
    begin, end = markers(name)
    m = re.search(re.escape(begin) + r"\n(.*?)\n" + re.escape(end), text, re.S)
    return None if m is None else m.group(1)


def replace_in(text: str, name: str, body: str) -> str:
    """``text`` with the block between ``name``'s markers replaced by ``body``."""
    begin, end = markers(name)
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise ValueError(f"README.md has no {begin} ... {end} block")
    return pattern.sub(lambda _: f"{begin}\n{body}\n{end}", text)


def cell(v: float | None, digits: int = 3) -> str:
    """A generated table's figure to ``digits`` decimals, ``-`` where there is none."""
    return "-" if v is None else f"{v:.{digits}f}"


def write(blocks: dict[str, str]) -> None:
    """Replace each named block of README.md by its new body."""
    text = README.read_text()
    for name, body in blocks.items():
        text = replace_in(text, name, body)
    README.write_text(text)


def load(script: str) -> ModuleType:
    """Import the generator ``docs/<script>.py`` (the docs folder is no package)."""
    if str(ROOT / "docs") not in sys.path:
        sys.path.insert(0, str(ROOT / "docs"))
    spec = importlib.util.spec_from_file_location(script, ROOT / "docs" / f"{script}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(doc: str, generate: Callable[[], dict[str, str]]) -> None:
    """A generator's command line: print the blocks ``generate()`` returns (by name),
    and with ``--write`` replace them in README.md. ``doc``: the generator's docstring
    (its first line is the help)."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--write", action="store_true", help="replace the blocks in README.md")
    args = p.parse_args()
    blocks = generate()
    if args.write:
        write(blocks)
    for name, text in blocks.items():
        print(f"{name}:\n{text}\n" if len(blocks) > 1 else text)
