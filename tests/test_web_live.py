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
    assert h.t.shape == (61,) and h.t[-1] == pytest.approx(7.98) and h.t[0] == pytest.approx(4.98)
    truth = wh.formation_at(h.t)
    expect = error_norm(truth["state"][:, :, :3], truth["reference"])
    np.testing.assert_allclose(h.tracking, expect, atol=0.01)
    np.testing.assert_allclose(h.tracking_rms, swarm_rms(h.tracking))
    assert len(src.path(0)) <= 400
    assert src.path(0)[0] == pytest.approx(wh.formation_at(8 - 5.0)["state"][0, 0, :3], abs=0.1)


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
