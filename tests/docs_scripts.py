"""The README's generators in docs/ (scripts, not a package), as the tests import them."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent.parent / "docs"
if str(DOCS) not in sys.path:
    sys.path.insert(0, str(DOCS))
readme_blocks = importlib.import_module("readme_blocks")
