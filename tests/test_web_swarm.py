"""Facts the web view takes from swarm: the controller names, the formation graph (with
the pinning to the leader), the slots about an offset leader."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import web_helpers as wh

from swarm.link.messages import Flags
from web.live import LiveSource
from web.replay import ReplaySource
from web.view import SwarmView

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------
# facts the view takes from swarm: controller names, the formation graph, the slots

OFFSET_LEADER_SCENARIO = """\
# Four drones in a chain 0 <- 1 <- 2 <- 3, drone 3 also pinned to the leader; the leader
# has an offset of its own, and the offsets turn with the path.
name = "offset_leader"
duration_s = 4.0
seed = 1

[trajectory]
kind = "circle"
position_m = [0.0, 0.0, 3.0]
radius_m = 5.0
period_s = 20.0
start_s = 0.0
ramp_s = 0.0

[formation]
leader = 0
edges = [[1, 0], [2, 1], [3, 2]]
pinned = [3]
frame = "path"
{drones}"""


def _offset_leader_scenario() -> Any:
    from swarm.scenario import parse_scenario

    offsets = [(1.0, 0.5, 0.0), (-0.5, 1.5, 0.0), (-2.0, 0.5, 0.0), (-3.5, 1.5, 0.5)]
    drones = "".join(f"\n[[drone]]\nid = {i}\ninitial_position_m = [{5 + o[0]}, {o[1]}, 3.0]\n"
                     f"offset_m = [{o[0]}, {o[1]}, {o[2]}]\n" for i, o in enumerate(offsets))
    return parse_scenario(OFFSET_LEADER_SCENARIO.format(drones=drones), "offset_leader")


CHAIN_AND_PIN = [(0, 1), (0, 3), (1, 2), (2, 3)]  # (0, 3): drone 3 is pinned to the leader


def test_controller_labels_follow_the_names_swarm_gives() -> None:
    from swarm.analysis.compare import CONTROLLERS
    from swarm.engine.sim import controller_name
    from web.names import long_label, short_label, split_controller

    for name, (kind, coupling) in CONTROLLERS.items():
        assert controller_name(kind, coupling, 3) == name
        assert split_controller(name) == (kind, coupling)
    assert short_label("decentralised_ladrc") == "dec LADRC"
    assert long_label("decentralised_pd") == "decentralised PD"
    assert short_label("consensus_smc") == "cons SMC"  # a kind compare does not run
    assert long_label(controller_name("ladrc", "decentralised", 1)) == "ladrc"  # one drone


@pytest.mark.network  # a viser server
def test_a_decentralised_run_is_labelled_decentralised(tmp_path: Path, server: Any) -> None:
    """A run of ``simulate(..., coupling="decentralised")`` written by swarm.analysis.report is
    shown as decentralised: the panel, and the compare legends, from its manifest."""
    from swarm.analysis.report import write_run
    from swarm.engine.sim import simulate
    from swarm.scenario import parse_scenario

    scenario = parse_scenario(wh.SMALL_PATH_SCENARIO.format(duration=1.0))
    out = write_run(simulate(scenario, coupling="decentralised"), tmp_path / "dec",
                    plots=False)
    src = ReplaySource(out)
    assert src.controller == "decentralised_ladrc"
    view = SwarmView(server, src, playing=False)
    assert view.txt_ctrl.value == "decentralised_ladrc"
    assert src.edges == [(0, 1), (0, 2)]  # the manifest's graph (swarm.analysis.report.graph_edges)


@pytest.mark.network  # live_on_bus serves the view
def test_a_decentralised_launch_is_labelled_decentralised() -> None:
    """``swarm launch --coupling decentralised --web``: the live view names the
    controller as the run's manifest will (swarm.engine.sim.controller_name), not consensus."""
    from swarm.scenario import load_scenario
    from web.app import live_on_bus, scenario_settings

    scenario = load_scenario(REPO / "scenarios" / "triangle_wind.toml")
    assert scenario_settings(scenario)["controller"] == "consensus_ladrc"
    assert scenario_settings(scenario, kind="pd", coupling="decentralised")[
        "controller"] == "decentralised_pd"
    callback = live_on_bus("127.0.0.1", 0, coupling="decentralised", announce=lambda _: None)
    view = callback(wh.FakeBus("tw"), scenario, "tw-dec")
    try:
        assert view.layers[0].source.controller == "decentralised_ladrc"
        assert view.txt_ctrl.value == "decentralised_ladrc"
    finally:
        view.close()


def test_edges_include_the_pinning_to_the_leader(tmp_path: Path) -> None:
    """The drawn graph is swarm.analysis.report.graph_edges (adjacency and pinning), for a live
    source given the scenario and for a replay whose manifest names no edges; not the
    scenario's edge list alone, nor a complete graph."""
    from swarm.analysis.report import graph_edges
    from swarm.scenario import scenario_to_toml
    from web.app import live_source, scenario_settings

    scenario = _offset_leader_scenario()
    assert sorted(map(tuple, graph_edges(scenario))) == [(1, 0), (2, 1), (3, 0), (3, 2)]
    assert scenario_settings(scenario)["edges"] == CHAIN_AND_PIN
    assert live_source(wh.FakeBus(), scenario).edges == CHAIN_AND_PIN
    assert LiveSource(wh.FakeBus(), scenario=scenario).edges == CHAIN_AND_PIN
    d = wh.write_run_dir(tmp_path / "r", n=3, scenario=False)
    # the same run, four drones and the chain's scenario, and no edges in the manifest
    with np.load(d / "trajectory.npz") as npz:
        arrays = dict(npz)
    for key in ("state", "reference", "rotor_speed", "wind", "disturbance_estimate",
                "alive"):
        arrays[key] = np.concatenate([arrays[key], arrays[key][:, -1:]], axis=1)
    arrays["drone_ids"] = np.arange(4)
    np.savez(d / "trajectory.npz", **arrays)
    (d / "scenario.toml").write_text(scenario_to_toml(scenario))
    assert ReplaySource(d).edges == CHAIN_AND_PIN
    (d / "scenario.toml").unlink()
    assert len(ReplaySource(d).edges) == 6  # no graph known: the guess, a complete graph


def test_slots_account_for_the_leader_offset() -> None:
    """Each drone's slot is the plan plus its offset from the leader's (turned with the
    path): the planned path puts the leader on the plan itself, and drones placed on
    their slots about the leader have no formation error."""
    from swarm.formation.trajectory import evaluate
    from web.app import planned_path

    scenario = _offset_leader_scenario()
    off = np.array([d.offset_m for d in scenario.drones])
    assert np.linalg.norm(off[0]) > 1.0  # the leader's own offset is not zero
    pts = planned_path(scenario).reshape(400, 4, 3)
    t = np.linspace(0.0, scenario.duration_s, 400)
    plan = evaluate(scenario.trajectory, t)[:, 0:3]
    np.testing.assert_allclose(pts[:, 0], plan, atol=1e-9)  # the leader flies the plan
    # at t = 0 the circle heads along +y (90 deg): (dx, dy) turns to (-dy, dx)
    rel0 = off - off[0]
    np.testing.assert_allclose(pts[0] - plan[0],
                               np.column_stack([-rel0[:, 1], rel0[:, 0], rel0[:, 2]]),
                               atol=1e-6)
    for i in range(4):  # and the slots keep their distances all the way round
        np.testing.assert_allclose(np.linalg.norm(pts[:, i] - pts[:, 0], axis=1),
                                   np.linalg.norm(rel0[i]), atol=1e-9)
    # a live swarm exactly on those slots, about a leader off its plan, has no error
    bus = wh.FakeBus()
    src = LiveSource(bus, scenario=scenario)
    k = 123
    lead = plan[k] + np.array([0.3, -0.2, 0.1])
    for i in range(4):
        state = np.zeros(12)
        state[0:3] = lead + (pts[k, i] - pts[k, 0])
        bus.publish_state(wh.FakeStateMessage("unit", i, 1, float(t[k]), state, np.zeros(4),
                                              pts[k, i], np.full(4, 400.0),
                                              Flags.LEADER if i == 0 else 0))
    np.testing.assert_allclose(src.frame().formation, 0.0, atol=1e-9)
