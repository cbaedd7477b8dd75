"""What a benchmark's figures were measured on: the facts each ``--json`` output carries
(a module beside the scripts, which run with this folder first on ``sys.path``)."""

from __future__ import annotations

import os
import platform
from typing import Any


def facts(numba_threads: bool = False) -> dict[str, Any]:
    """Cores, platform, Python, the 1-minute load average (None where the OS has none),
    and with ``numba_threads`` numba's version and thread count."""
    try:
        load: float | None = os.getloadavg()[0]
    except OSError:
        load = None
    out: dict[str, Any] = {"cores": os.cpu_count(), "platform": platform.platform(),
                           "python": platform.python_version(), "load_average_1min": load}
    if numba_threads:
        import numba

        out.update(numba=numba.__version__, numba_threads=numba.get_num_threads())
    return out
