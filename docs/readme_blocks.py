"""Generated blocks of README.md and the documentation site's pages (docs/*.md): the
one place that finds and replaces them.

A block sits between ``<!-- NAME: begin -->`` and ``<!-- NAME: end -->``, on exactly one
page (:func:`page_of`), so that a section moves between pages with its markers and
nothing else changes. The generators beside this file (``formation_table.py``,
``paper_tables.py``, ...) write theirs with ``--write``; the tests read them back and
compare (:func:`shown`; ``load`` imports a generator).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def pages() -> list[Path]:
    """README.md and the site's pages."""
    return [README, *sorted((ROOT / "docs").glob("*.md"))]


def page_of(name: str) -> Path:
    """The one page that holds block ``name``.

    Raises:
        ValueError: no page holds it, or more than one does.
    """
    begin, _ = markers(name)
    found = [p for p in pages() if begin in p.read_text()]
    if len(found) != 1:
        where = ", ".join(str(p.relative_to(ROOT)) for p in found) or "no page"
        raise ValueError(f"block {name!r}: expected on one page, found on {where}")
    return found[0]


def shown(name: str) -> str | None:
    """What the pages show between ``name``'s markers (None if no page has them)."""
    try:
        return block(page_of(name).read_text(), name)
    except ValueError:
        return None


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}: begin -->", f"<!-- {name}: end -->"


def block(text: str, name: str) -> str | None:
    """What page ``text`` holds between ``name``'s markers, None if it has none."""
    begin, end = markers(name)
    m = re.search(re.escape(begin) + r"\n(.*?)\n" + re.escape(end), text, re.S)
    return None if m is None else m.group(1)


def replace_in(text: str, name: str, body: str) -> str:
    """``text`` with the block between ``name``'s markers replaced by ``body``."""
    begin, end = markers(name)
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise ValueError(f"the page has no {begin} ... {end} block")
    return pattern.sub(lambda _: f"{begin}\n{body}\n{end}", text)


def measured(path: Path) -> dict:
    """A bench script's saved ``--json`` output, read as strict JSON.

    Raises:
        ValueError: it holds NaN or Infinity.
    """
    def refuse(constant: str) -> None:
        raise ValueError(f"{path}: not strict JSON: {constant}")

    return json.loads(path.read_text(), parse_constant=refuse)


def cell(v: float | None, digits: int = 3) -> str:
    """A generated table's figure to ``digits`` decimals, ``-`` where there is none."""
    return "-" if v is None else f"{v:.{digits}f}"


def write(blocks: dict[str, str]) -> None:
    """Replace each named block, on its page, by its new body."""
    for name, body in blocks.items():
        page = page_of(name)
        page.write_text(replace_in(page.read_text(), name, body))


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
    and with ``--write`` replace them on their pages. ``doc``: the generator's docstring
    (its first line is the help)."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--write", action="store_true", help="replace the blocks on their pages")
    args = p.parse_args()
    blocks = generate()
    if args.write:
        write(blocks)
    for name, text in blocks.items():
        print(f"{name}:\n{text}\n" if len(blocks) > 1 else text)
