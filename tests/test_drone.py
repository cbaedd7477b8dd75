"""A drone's addressing and re-sending, on real Zenoh sessions in this process.

The drone is ``agents.drone.Drone`` on its own bus; a second bus plays a neighbour and
reads what is addressed to it. The scenario is the triangle with its followers'
mutual edges removed: a tree, where drone 1 reads drone 0 and nobody reads drone 1.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from agents.drone import Drone, DroneOptions
from swarm.link.lockstep import KEEP_SENT, PACE_TICKS, SLACK_TICKS, StateInbox
from swarm.link.messages import Flags
from swarm.link.transport import Endpoints, ZenohBus, free_tcp_endpoint
from swarm.scenario import load_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parents[1]
RUN = "drone-test"
DEADLINE_S = 5.0

pytestmark = pytest.mark.network  # the tree fixture opens three Zenoh sessions


def wait_until(pred, timeout_s: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)  # polling interval, not synchronisation
    return pred()


@pytest.fixture
def tree(tmp_path: Path) -> Iterator[tuple[Drone, ZenohBus, ZenohBus]]:
    """Drone 1 of the tree on its bus, and two neighbour buses that read what is
    addressed to drone 0 and to drone 2."""
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    s = replace(s, duration_s=2.0, formation=replace(s.formation, edges=((1, 0), (2, 0))))
    path = tmp_path / "tree.toml"
    path.write_text(scenario_to_toml(s))
    hub = free_tcp_endpoint()
    own = ZenohBus(RUN, Endpoints(listen=(hub,)))
    others = [ZenohBus(RUN, Endpoints(connect=(hub,))) for _ in range(2)]
    try:
        drone = Drone(DroneOptions(scenario=path, drone_id=1, run_id=RUN, out=tmp_path),
                      s, own)
        yield drone, *others
    finally:
        for bus in (own, *others):
            bus.close()


def neighbour(bus: ZenohBus, drone_id: int, drone: Drone) -> StateInbox:
    """What ``bus``, as drone ``drone_id``, receives; once ``drone``'s session knows it
    (its subscription is declared before its liveliness token, on the same link)."""
    inbox = StateInbox(feed=bus.state_feed(for_id=drone_id))
    bus.declare_alive(drone_id)
    assert not drone.bus.wait_alive({drone_id}, DEADLINE_S)
    return inbox


def test_a_leaf_tells_its_talker_how_far_it_is_every_pace_ticks(tree) -> None:
    drone, as_0, _ = tree
    talker = neighbour(as_0, 0, drone)
    assert drone.talkers() == {0} and drone.listeners() == set()
    ticks = range(4 * PACE_TICKS + 1)
    for k in ticks:
        drone.send(drone.message(k))
    # One link delivers in order: once the last (a paced one) is in, all before it are.
    assert wait_until(lambda: ticks[-1] in talker.ticks())
    assert talker.ticks() == [k for k in ticks if k % PACE_TICKS == 0]


def test_a_successor_resends_its_recent_states_to_its_new_listener(tree) -> None:
    drone, _, as_2 = tree
    listener = neighbour(as_2, 2, drone)
    sent = 2 * KEEP_SENT
    for k in range(sent):
        drone.send(drone.message(k))
    assert drone.listeners() == set()  # so far nothing goes to drone 2
    drone.lost_q.put(0)  # the leader is lost: drone 1 (the named successor) takes over
    drone.handle_losses()
    assert drone.talkers() == set() and drone.listeners() == {2}
    # Drone 2 may be as far behind drone 1 as the old leader let it be: SLACK_TICKS,
    # and up to PACE_TICKS - 1 more that the leader had not yet heard of.
    needed = set(range(sent - SLACK_TICKS - PACE_TICKS + 1, sent))
    assert wait_until(lambda: sent - 1 in listener.ticks()), listener.ticks()
    assert needed <= set(listener.ticks()), listener.ticks()
    got = listener.wait_for(min(needed), {1}, 0.0).messages[1]
    assert got.flags & Flags.RESEND
