"""The one schema of the logged arrays (swarm.engine.logs): what the engine, the launcher and the
run directory share."""

from __future__ import annotations

import numpy as np

from swarm.analysis import rundir
from swarm.engine import logs
from swarm.engine.logs import Logs


def test_empty_logs_have_each_arrays_shape_and_fill() -> None:
    lg = Logs.empty(5, 3, 0.02)
    np.testing.assert_allclose(lg.t, np.arange(5) * 0.02)
    for f in logs.LOGGED:
        a = getattr(lg, f.name)
        width = f.metadata["width"]
        assert a.shape == ((5, 3) if width is None else (5, 3, width)), f.name
        assert a.dtype == f.metadata["dtype"], f.name
    assert np.isnan(lg.state).all() and (lg.saturation == 0).all()


def test_logs_on_disk_read_back_and_reassembled(tmp_path) -> None:
    part = Logs.on_disk(tmp_path / "d", 4, 1, 0.1)
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == sorted(logs.FILES)
    rng = np.random.default_rng(1)
    for a in part.arrays().values():
        a[:] = rng.integers(0, 7, a.shape) if a.dtype == np.int64 else rng.normal(size=a.shape)
    back = Logs.load(tmp_path / "d", 0.1)
    whole = Logs.empty(4, 3, 0.1)
    whole.put(2, back)
    for name in logs.NAMES:
        np.testing.assert_array_equal(getattr(whole, name)[:, 2], getattr(part, name)[:, 0])
        np.testing.assert_array_equal(getattr(whole.drones(slice(2, 3)), name),
                                      getattr(part, name))
    assert np.isnan(whole.state[:, :2]).all()


def test_run_directory_stores_every_logged_array() -> None:
    assert set(logs.NAMES) <= set(rundir.ARRAYS)
    assert set(rundir.ARRAYS) - set(logs.NAMES) == {"t", "alive", "drone_ids", "leader_id"}
