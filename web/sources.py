"""The web view's sources under their former home: ``from web.sources import ...`` keeps
working (``swarm replay`` catches :class:`RunFormatError` from here). New code imports
from the modules that define them: :mod:`web.model`, :mod:`web.replay`, :mod:`web.live`.
"""

from __future__ import annotations

from web.live import LiveSource, formation_errors_at
from web.model import (
    FORMATION,
    TRACKING,
    Event,
    Frame,
    History,
    Source,
    SourceStats,
    WindField,
    swarm_rms,
)
from web.replay import (
    COMPARE_CONTROLLERS,
    CompareSource,
    ReplaySource,
    RunFormatError,
    is_compare_dir,
    load_source,
)

__all__ = [
    "COMPARE_CONTROLLERS",
    "FORMATION",
    "TRACKING",
    "CompareSource",
    "Event",
    "Frame",
    "History",
    "LiveSource",
    "ReplaySource",
    "RunFormatError",
    "Source",
    "SourceStats",
    "WindField",
    "formation_errors_at",
    "is_compare_dir",
    "load_source",
    "swarm_rms",
]
