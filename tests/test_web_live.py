"""The web view's live source (web/live.py) without a browser: counting what a bus
delivers, liveliness, the formation error and history, and ``live_on_bus`` (what
``swarm launch --web`` calls) on a :class:`web_helpers.FakeBus`."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import web_helpers as wh

from swarm.analysis.metrics import error_norm
from swarm.link.messages import Flags
from web.live import LiveSource
from web.model import FORMATION, TRACKING, swarm_rms
from web.view import SwarmView

REPO = Path(__file__).resolve().parents[1]


def _msg(drone: int, tick: int, t: float, flags: int = 0, i: int = 0) -> Any:
    s = wh.formation_at(t)
    return wh.FakeStateMessage("unit", drone, tick, t, s["state"][0, i], np.zeros(4),
                               s["reference"][0, i], s["rotor_speed"][0, i], flags)


def test_live_counts_late_duplicate_dropped_and_malformed() -> None:
    bus = wh.FakeBus()
    src = LiveSource(bus)
    assert src.frame() is None and len(src.drone_ids) == 0
    for tick in (0, 20, 40, 100, 60, 100):  # stride 20: 60 and 80 missing, 60 late, dup 100
        bus.publish_state(_msg(0, tick, tick / 1000, flags=Flags.LEADER))
    bus.publish_state(_msg(1, 0, 0.0, flags=Flags.RESEND, i=1))
    bus.publish_state(_msg(1, 0, 0.0, flags=Flags.RESEND, i=1))
    bus.publish_state(wh.FakeStateMessage("unit", 2, 0, 0.0, np.zeros(11), np.zeros(4),
                                          np.zeros(3), np.zeros(4)))
    st = src.stats()
    assert (st.received, st.late, st.duplicate, st.dropped, st.malformed) == (5, 1, 2, 2, 1)
    assert st.bus == {"sent": 9}
    assert "dropped 2, late 1" in st.describe()
    f = src.frame()
    np.testing.assert_array_equal(f.drone_ids, [0, 1])
    assert f.t == pytest.approx(0.1) and f.leader == 0


def test_live_liveliness_and_crash_grey_out() -> None:
    bus = wh.FakeBus()
    src = LiveSource(bus, drone_ids=[0, 1, 2])
    bus.set_alive(2, False)  # lost before its first message
    for i in range(3):
        bus.publish_state(_msg(i, 1, 0.02, i=i, flags=Flags.LEADER if i == 0 else 0))
    bus.publish_state(_msg(7, 1, 0.02))  # not one of ours
    np.testing.assert_array_equal(src.frame().alive, [True, True, False])
    bus.publish_state(_msg(1, 2, 0.04, flags=Flags.CRASHED, i=1))
    np.testing.assert_array_equal(src.frame().alive, [True, False, False])
    kinds = [(e.kind, e.drone_id) for e in src.events()]
    assert kinds == [("drone_lost", 2), ("drone_lost", 1)]
    bus.set_alive(2, True)
    assert src.frame().alive[2] and src.events()[-1].kind == "drone_back"


def test_states_are_taken_in_order_when_read_and_never_pile_up() -> None:
    """The transport's thread only queues a state; whatever reads takes them first. A
    liveliness loss that comes after a drone's states is stamped with their time, and a
    source nobody reads keeps at most MAX_PENDING states queued, losing none."""
    from web.live import MAX_PENDING

    bus = wh.FakeBus()
    src = LiveSource(bus, drone_ids=[0, 1])
    n = 2 * MAX_PENDING + 10
    for k in range(n):
        bus.publish_state(wh.FakeStateMessage("unit", k % 2, k // 2, 0.02 * (k // 2),
                                              np.zeros(12), np.zeros(4), np.zeros(3),
                                              np.zeros(4), 0))
        assert len(src._pending) <= MAX_PENDING
    bus.set_alive(1, False)  # (after all of them)
    last_t = 0.02 * ((n - 1) // 2)
    assert [(e.kind, e.drone_id, e.t) for e in src.events()] == [("drone_lost", 1, last_t)]
    got = src.stats()
    assert (got.received, got.dropped, got.late, got.duplicate) == (n, 0, 0, 0)
    assert src.drone_detail(1)["tick"] == (n - 1) // 2


def test_live_says_when_the_safety_filter_acts() -> None:
    """A spell of states flagged FILTERED is one event, at its first state."""
    bus = wh.FakeBus()
    src = LiveSource(bus, drone_ids=[0, 1])
    flags = [0, Flags.FILTERED, Flags.FILTERED, 0, Flags.FILTERED | Flags.SATURATED]
    for tick, f in enumerate(flags, start=1):
        bus.publish_state(_msg(1, tick, tick * 0.02, flags=f, i=1))
    got = [(e.kind, e.drone_id, e.t) for e in src.events()]
    assert got == [("safety_filter", 1, pytest.approx(0.04)),
                   ("safety_filter", 1, pytest.approx(0.10))]


def test_live_formation_error_with_a_scenario() -> None:
    """With the scenario, the live source measures each drone against its slot about
    the flagged leader, as swarm.analysis.report does; without, it says it cannot."""
    report = pytest.importorskip("swarm.analysis.report")
    scenario = wh.synthetic_scenario()
    bus = wh.FakeBus()
    src = LiveSource(bus, scenario=scenario, history_dt=0.02)
    plain = LiveSource(bus)
    for k in range(150):  # 3 s at 50 Hz
        t = k * 0.02
        sample = wh.formation_at(t)
        for i in range(3):
            bus.publish_state(wh.make_message("unit", i, k, t, sample, i, i == 0))
    f = src.frame()
    expect = report.formation_errors(scenario, np.array([f.t]), f.positions[None], [0])[0]
    np.testing.assert_allclose(f.formation, expect, atol=1e-9)
    assert f.formation[0] == 0.0 and f.formation[1] > 0.05
    h = src.history(None, window=2.0, max_points=40)
    truth = wh.formation_at(h.t)["state"][:, :, 0:3]
    np.testing.assert_allclose(h.formation, report.formation_errors(
        scenario, h.t, truth, np.zeros(len(h.t), int)), atol=0.02)
    np.testing.assert_allclose(h.formation_rms, np.sqrt((h.formation[:, 1:] ** 2).mean(axis=1)))
    assert src.formation_note is None
    assert plain.frame().formation is None and "no scenario" in plain.formation_note
    assert np.isnan(plain.history(None, 2.0, 40).formation).all()


def test_live_hears_the_monitor_keys_when_told_and_the_panel_shows_what_was_sent() -> None:
    """``monitor=True`` (a mesh launch's view) hears the monitor copies and not the
    states; the drone panel shows the LESO estimates the drone sent."""
    from swarm.link.messages import own_state
    from swarm.link.transport import InProcessHub

    hub = InProcessHub()
    drone, bus = hub.bus("unit"), hub.bus("unit")
    on_monitor, on_states = LiveSource(bus, monitor=True), LiveSource(bus)
    sample = wh.formation_at(0.0)
    estimate = np.array([0.5, -1.25, 2.0, 0.125])
    msg = own_state("unit", 4, 7, 0.14, sample["state"][0, 0], estimate,
                    sample["reference"][0, 0], sample["rotor_speed"][0, 0], np.zeros(3),
                    wall_s=1.0)
    drone.publish_monitor(msg)
    assert on_monitor.stats().received == 1 and on_states.stats().received == 0
    detail = on_monitor.drone_detail(4)
    np.testing.assert_array_equal(detail["estimate"], estimate)
    assert detail["tick"] == 7 and detail["received"] == 1
    np.testing.assert_array_equal(detail["rotor_speed"], sample["rotor_speed"][0, 0])
    drone.publish_state(replace(msg, tick=8))
    assert on_states.stats().received == 1 and on_monitor.stats().received == 1


def test_the_panel_shows_the_drone_s_own_link_report() -> None:
    """A drone's own account of its link (LinkReport) reaches the view's source, the
    newest kept, and the panel's lines say what it sent and took, and how old the states
    it flew on were."""
    from swarm.link.messages import LinkReport, encode_report
    from swarm.link.transport import InProcessHub
    from web.cockpit import link_lines

    hub = InProcessHub()
    drone, bus = hub.bus("unit"), hub.bus("unit")
    src = LiveSource(bus, monitor=True)
    sample = wh.formation_at(0.0)
    drone.publish_monitor(wh.make_message("unit", 2, 40, 0.8, sample, 2, False))
    assert src.drone_detail(2)["link"] is None
    assert link_lines(None, 50.0) == ["its own link report: none yet"]
    newer = LinkReport("unit", 2, 40, 45, 3, ((0, 41, 39), (1, 40, -1)))
    drone.publish_report(newer)
    drone.publish_report(LinkReport("unit", 2, 30, 31, 1, ((0, 31, 30),)))  # older: kept out
    assert src.drone_detail(2)["link"] == newer
    assert link_lines(newer, 50.0) == [
        "it sent 45 states (3 re-sends) by tick 40",
        "it took: d0 41 (20 ms old), d1 40 (not flown on)"]
    # malformed, or in another drone's name (its key): counted and dropped
    drone.publish_raw("swarm/unit/drone/5/report", b"\x00" * 30)
    drone.publish_raw("swarm/unit/drone/5/report", encode_report(replace(newer, tick=99)))
    assert bus.stats.malformed == 2 and src.drone_detail(2)["link"] == newer


def test_live_history_is_resampled_and_windowed() -> None:
    bus = wh.FakeBus()
    src = LiveSource(bus, history_s=5.0, history_dt=0.02)
    for k in range(400):  # 8 s at 50 Hz, drone 1 at half the rate
        t = k * 0.02
        sample = wh.formation_at(t)
        for i in range(3):
            if i != 1 or k % 2 == 0:
                bus.publish_state(wh.make_message("unit", i, k, t, sample, i, i == 0))
    h = src.history(None, window=3.0, max_points=61)
    # (on the grid of 0.05 s steps: from the first step past 7.98 - 3 to the last before 7.98)
    np.testing.assert_allclose(h.t, np.arange(100, 160) * 0.05, rtol=0, atol=1e-9)
    truth = wh.formation_at(h.t)
    expect = error_norm(truth["state"][:, :, :3], truth["reference"])
    np.testing.assert_allclose(h.tracking, expect, atol=0.01)
    np.testing.assert_allclose(h.tracking_rms, swarm_rms(h.tracking))
    assert len(src.path(0)) <= 400
    assert src.path(0)[0] == pytest.approx(wh.formation_at(8 - 5.0)["state"][0, 0, :3], abs=0.1)


def test_drones_heard_at_the_same_ticks_keep_history_rows_at_the_same_times() -> None:
    """A history row is the first state in each history_dt-wide bin: drones first heard
    at different ticks (a view opened mid-run, a drone that joined late) keep their rows
    at the same times from then on, so the history interpolates them as one."""
    bus = wh.FakeBus()
    src = LiveSource(bus, history_s=5.0, history_dt=0.05)
    for k in range(200):  # 4 s at 50 Hz (the ring keeps 5); drone i first heard at tick i
        t = k * 0.02
        sample = wh.formation_at(t)
        for i in range(3):
            if k >= i:
                bus.publish_state(wh.make_message("unit", i, k, t, sample, i, i == 0))
    with src._lock:  # (which takes the states heard)
        rows = [src._tracks[i].ring.rows()[:, 0] for i in range(3)]
    np.testing.assert_array_equal(rows[0][1:], rows[1][1:])  # (after drone 2's first)
    np.testing.assert_array_equal(rows[0][1:], rows[2][1:])
    assert rows[1][0] != rows[2][0]  # (each drone's own first row)
    assert np.all(np.diff(np.floor(rows[0] / 0.05 + 1e-9)) == 1)  # one row a bin


@pytest.mark.network  # a viser server
def test_live_view_adds_drones_as_they_appear(server: Any) -> None:
    bus = wh.FakeBus()
    view = SwarmView(server, LiveSource(bus))
    view.step()  # nothing yet
    sample = wh.formation_at(0.0)
    bus.publish_state(wh.make_message("unit", 0, 0, 0.0, sample, 0, True))
    view.step()
    assert view.layers[0].ids == (0,)
    for i in (1, 2):
        bus.publish_state(wh.make_message("unit", i, 0, 0.0, sample, i, False))
    view._tick = 0
    view.step()
    assert view.layers[0].ids == (0, 1, 2)
    assert [s["label"] for s in view.plot_err.series[1:]] == ["d0", "d1", "d2", "swarm RMS"]
    assert view.layers[0].edge_pairs == [(0, 1), (0, 2), (1, 2)]
    # no scenario: only the tracking error, and the chart says why
    assert view.metric == TRACKING and "no scenario" in view.plot_err.title
    assert view.dd_metric.options == (view.dd_metric.value,)

@pytest.mark.network  # live_on_bus serves the view
def test_live_on_bus_takes_the_scenario() -> None:
    """``swarm launch --web`` hands its bus and scenario to ``live_on_bus``'s callback."""
    scenario_mod = pytest.importorskip("swarm.scenario")
    from web.app import live_on_bus, scenario_settings

    path = REPO / "scenarios" / "triangle_wind.toml"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    scenario = scenario_mod.load_scenario(path)
    lines: list[str] = []
    callback = live_on_bus("127.0.0.1", 0, announce=lines.append)
    bus = wh.FakeBus("tw")
    view = callback(bus, scenario, "tw-1234")
    try:
        assert lines == [f"live view of run tw-1234: {view.url}"]
        src = view.layers[0].source
        assert isinstance(src, LiveSource)
        assert src.controller == f"consensus_{scenario.controller.kind}"
        assert src.frame_points.shape == (400 * len(scenario.drones), 3)
        assert src.name == scenario.name and src.has_wind
        for i in scenario.drone_ids:
            bus.publish_state(_msg(i, 1, 1.0, i=i % 3))
        f = src.frame()
        assert f.leader == scenario.formation.leader
        # the scenario came along, so the live chart shows the formation error
        assert src.scenario is scenario and src.formation_note is None
        assert f.formation[scenario.leader_index] == 0.0 and np.isfinite(f.formation).all()
        assert view.metric == FORMATION
        np.testing.assert_allclose(f.wind, src.wind_field.velocity(1.0, f.positions))
        assert src.edges == scenario_settings(scenario)["edges"]
        view.step()
        assert view.layers[0].wind_shown
    finally:
        view.close()
    assert scenario_settings(None) == {}


@pytest.mark.parametrize("rows_of", ["same times", "shifted", "ragged"])
def test_each_drone_s_rings_are_interpolated_as_its_own(rows_of) -> None:
    """_interp_rings gives every drone the numbers of its own interpolation, at and
    between its samples, and held flat outside them: drones whose rows share their times
    (one pass), drones heard at other times, and rings of other lengths (down to one
    row)."""
    from web.live import _interp_rings, _interp_rows

    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.04, 0.08, 50))
    rings = []
    for i, k in enumerate([50, 50, 50, 2, 1] if rows_of == "ragged" else [50] * 5):
        ti = t[50 - k:] if rows_of == "same times" else t[50 - k:] + 0.007 * i
        rings.append(np.column_stack([ti, rng.normal(size=(k, 8))]))
    ts = np.concatenate([[t[0] - 1.0], np.linspace(t[0], t[-1], 77), t[10:13], [t[-1] + 1.0]])
    got = _interp_rings(ts, rings)
    assert got.shape == (len(ts), 5, 9)
    for i, r in enumerate(rings):
        np.testing.assert_allclose(got[:, i], _interp_rows(ts, r), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got[0, :, 1:], np.stack([r[0, 1:] for r in rings]))
    np.testing.assert_array_equal(got[-1, :, 1:], np.stack([r[-1, 1:] for r in rings]))


def test_the_history_kept_between_calls_is_the_history_worked_out_afresh() -> None:
    """A live view asks for the history again and again as states arrive: the rows it
    keeps from one call to the next (the settled grid points) give what a fresh
    computation of the same window gives, through a drone heard at half the rate, a
    leader change and a drone lost."""
    report = pytest.importorskip("swarm.analysis.report")  # noqa: F841  (the scenario's)
    scenario = wh.synthetic_scenario()
    bus = wh.FakeBus()
    src = LiveSource(bus, scenario=scenario, history_dt=0.02)
    calls = 0
    for k in range(500):  # 10 s at 50 Hz
        t = k * 0.02
        sample = wh.formation_at(t)
        leader = 0 if k < 240 else 2
        for i in range(3):
            if (i != 1 or k % 2 == 0) and not (i == 2 and k > 400):
                bus.publish_state(wh.make_message("unit", i, k, t, sample, i, i == leader))
        if k == 420:
            src._on_alive(2, False)  # (drone 2 silent since tick 400: lost)
        if k % 7 == 3:
            kept = src.history(None, window=4.0, max_points=81)
            src._grid = None  # (the same window, nothing kept)
            fresh = src.history(None, window=4.0, max_points=81)
            calls += 1
            for name in ("t", "positions", "tracking", "tracking_rms", "formation",
                         "formation_rms", "rotor_speed"):
                np.testing.assert_allclose(getattr(kept, name), getattr(fresh, name),
                                           rtol=0, atol=1e-12, equal_nan=True, err_msg=name)
            src.history(None, window=4.0, max_points=81)  # (keeps the grid again)
    assert calls > 60 and src._grid is not None


@pytest.mark.parametrize("appended", [3, 40, 250])
def test_a_ring_gives_the_rows_an_interpolation_from_a_time_needs(appended) -> None:
    """_Ring.since(t): from the newest row at or before t (the oldest kept if none is)
    to the newest, oldest first, also once the ring has wrapped round."""
    from web.live import _Ring

    ring = _Ring(100, 2)
    for k in range(appended):
        ring.append(np.array([0.1 * k, k]))
    kept = np.array([[0.1 * k, k] for k in range(max(0, appended - 100), appended)])
    for t in (-1.0, kept[0, 0], kept[len(kept) // 2, 0] + 0.05, kept[-1, 0], 1e9):
        j = max(int(np.searchsorted(kept[:, 0], t, side="right")) - 1, 0)
        np.testing.assert_array_equal(ring.since(t), kept[j:])
    assert ring.first_t() == kept[0, 0] and ring.last_t() == kept[-1, 0]
