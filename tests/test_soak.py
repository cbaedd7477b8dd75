"""``bench/soak.py``'s own arithmetic: the spells it groups deadline misses into, and the
machine's CPU shares it samples (the soak itself is a benchmark, not a test)."""

from __future__ import annotations

import importlib.util
import itertools
import sys
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("soak", ROOT / "bench" / "soak.py")
assert _spec is not None and _spec.loader is not None
soak = sys.modules["soak"] = importlib.util.module_from_spec(_spec)
# (bench/ is no package: the script, imported; it imports bench/machine.py as 'machine',
# so bench/ is on the path while it loads, and only then: its distributed.py would hide
# the dask package of that name from every later test)
sys.path.insert(0, str(ROOT / "bench"))
try:
    _spec.loader.exec_module(soak)
finally:
    sys.path.remove(str(ROOT / "bench"))

misses = st.lists(st.tuples(st.floats(0, 600, allow_nan=False), st.floats(0.02, 5.0),
                            st.integers(0, 11)), max_size=60)


@given(misses, st.floats(0.1, 5.0))
def test_spells_part_the_misses_at_every_gap_of_gap_s_or_more(missed, gap):
    spells = soak.miss_spells(missed, gap)
    assert sum(sp["misses"] for sp in spells) == len(missed)
    times = sorted(t for t, _, _ in missed)
    breaks = sum(b - a >= gap for a, b in itertools.pairwise(times))
    assert len(spells) == (breaks + 1 if times else 0)
    for a, b in itertools.pairwise(spells):
        assert b["from_s"] - a["to_s"] >= gap
    for sp in spells:
        inside = [m for m in missed if sp["from_s"] <= m[0] <= sp["to_s"]]
        assert len(inside) == sp["misses"]
        assert sp["drones"] == len({i for _, _, i in inside})
        assert sp["worst_late_s"] == max(late for _, late, _ in inside)


def test_the_machine_sample_is_shares_of_the_cpu_time_between_two_readings():
    before = {"user": 100, "idle": 300, "iowait": 50, "steal": 50}
    after = {"user": 200, "idle": 500, "iowait": 50, "steal": 150}
    t, load, steal, iowait = soak.machine_sample(60.0, before, after)
    assert (t, steal, iowait) == (60.0, 0.25, 0.0) and load >= 0.0
    assert soak.machine_sample(0.0, {}, {})[2:] == [None, None]
    now = soak.cpu_times()
    assert not now or {"user", "idle", "steal", "iowait"} <= set(now)
