"""ladrc-swarm: multi-agent quadrotor formation flight with Linear ADRC."""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

__version__ = "0.1.0"


def _use_numba_cache_for_this_source() -> None:
    """Point numba's on-disk cache at a folder keyed by a hash of this package's source.

    numba checks a cached kernel only against its own file, not the kernels it calls
    from other modules (the simulator inlines the model, controllers and wind), so a
    change in one of those would silently reuse stale machine code. A folder per source
    hash rules that out, and works where site-packages is read-only.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    digest = hashlib.sha1()
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    folder = str(base / "ladrc-swarm" / f"numba-{digest.hexdigest()[:16]}")
    os.environ["NUMBA_CACHE_DIR"] = folder  # read when numba is first imported
    if "numba" in sys.modules:
        from numba.core import config

        config.CACHE_DIR = folder  # type: ignore[attr-defined]


_use_numba_cache_for_this_source()
