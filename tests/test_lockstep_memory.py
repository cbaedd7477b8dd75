"""The drone's lock-step protocol in one process, on the in-process bus: no socket.

Each drone is ``agents.drone.main`` on a thread, on its own ``InProcessBus`` of one
``InProcessHub``; a test bus plays the launcher (waits until every drone is alive, says
start, hears every state). The run must equal the in-process engine to 1e-9 m, the
project's invariant, as ``tests/test_distributed.py`` checks with processes over Zenoh.

A lost drone is one whose bus dies mid-run, as a killed process's session does. It dies
at a chosen tick: it never sends its tick-``K`` state, and its token goes only once every
drone that reads it has sent its own tick-``K`` state (so each of them waits for the lost
one's and sees the loss on tick ``K``, whatever the threads' timing). The engine's
reference for that is :func:`engine_with_losses`: ``swarm.engine.sim``'s own pieces, stepped
as ``simulate`` steps them, with the drone dropped from the graph on tick ``K``.
"""

from __future__ import annotations

import inspect
import json
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import agents.drone
from agents.drone import EXIT_ID_IN_USE, EXIT_OK, DroneOptions, main
from swarm.control import kinds
from swarm.engine.logs import Logs
from swarm.engine.sim import DroneSet, simulate
from swarm.formation import consensus
from swarm.formation.references import References
from swarm.link.launch import Coordinator, fetch_logs
from swarm.link.lockstep import StateInbox
from swarm.link.messages import Command, ControlMessage, Flags, StateMessage, encode_state
from swarm.link.transport import (
    Bus,
    IdInUseError,
    InProcessBus,
    InProcessHub,
    logs_key,
    state_key,
    tick_key,
)
from swarm.link.transport.keys import key_matches
from swarm.scenario import Detour, Leader, Scenario, load_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parents[1]
RUN = "memory"
DEADLINE_S = 120.0  # for a whole run on a shared 2-core machine [s]
LOSS_TICK = 60  # the tick a lost drone never sends (1.2 s at comm_hz = 50)


def wait_until(pred: Callable[[], bool], timeout_s: float = DEADLINE_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.002)  # polling interval, not synchronisation
    return pred()


def scenario_file(tmp: Path, seconds: float, **changes: object) -> tuple[Path, Scenario]:
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    s = replace(s, duration_s=seconds, **changes)
    path = tmp / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    return path, load_scenario(path)


class Killed(Exception):
    """Ends a drone's thread the way SIGKILL ends its process (no last state, no logs
    closed, no ``done.json``)."""


class DiesAtTick(InProcessBus):
    """A drone's bus that dies instead of sending the drone's state of tick ``tick``:
    once ``readers_waiting()`` (every drone that reads it has sent its own tick-``tick``
    state), it closes (its token goes, as a killed process's) and raises :class:`Killed`."""

    def __init__(self, hub: InProcessHub, run_id: str, tick: int,
                 readers_waiting: Callable[[], bool]) -> None:
        super().__init__(hub, run_id)
        self.tick, self.readers_waiting = tick, readers_waiting

    def publish_state(self, msg: StateMessage, to: Iterable[int] | None = None) -> None:
        if msg.tick >= self.tick and not msg.flags & Flags.RESEND:
            assert wait_until(self.readers_waiting), "its readers never reached the tick"
            self.close()
            raise Killed
        super().publish_state(msg, to)


class Fleet:
    """Drones on threads, each on its own bus of one hub, and the launcher's bus."""

    def __init__(self, path: Path, scenario: Scenario, out: Path, star: bool = False,
                 dies_at: dict[int, int] | None = None) -> None:
        self.path, self.s, self.out, self.star = path, scenario, out, star
        self.ids = scenario.drone_ids
        self.hub = InProcessHub()
        self.launcher = self.hub.bus(RUN)
        self.newest: dict[int, int] = {}  # the newest tick each drone has published
        self._lock = threading.Lock()
        self.launcher.subscribe_states(self._heard)
        self.coordinator = None
        if star:  # the launcher relays every tick, as swarm launch --topology star
            self.coordinator = Coordinator(self.launcher, set(self.ids))
            self.launcher.subscribe_state_payloads(self.coordinator.put)
        graph = consensus.build_graph(scenario)
        self.buses: dict[int, InProcessBus] = {}
        for i in self.ids:
            tick = (dies_at or {}).get(i)
            if tick is None:
                self.buses[i] = self.hub.bus(RUN)
                continue
            readers = {self.ids[j] for j in consensus.listeners(graph, self.ids.index(i))}
            self.buses[i] = DiesAtTick(self.hub, RUN, tick,
                                       lambda r=readers, k=tick: self.all_sent(r, k))
        self.codes: dict[int, int | str] = {}

    def _heard(self, msg: StateMessage) -> None:
        with self._lock:
            self.newest[msg.drone_id] = max(msg.tick, self.newest.get(msg.drone_id, -1))

    def all_sent(self, ids: set[int], tick: int) -> bool:
        with self._lock:
            return all(self.newest.get(i, -1) >= tick for i in ids)

    def _fly(self, drone_id: int) -> None:
        bus = self.buses[drone_id]
        opts = DroneOptions(scenario=self.path, drone_id=drone_id, run_id=RUN, out=self.out,
                            star=self.star, probe_s=0.0, stall_timeout_s=30.0)
        try:
            self.codes[drone_id] = main(opts, bus)
        except Killed:
            self.codes[drone_id] = "killed"
        finally:
            bus.close()  # (the process exits: its token goes)

    def fly(self) -> dict[int, int | str]:
        """Start every drone, say start once all are alive, wait for every thread."""
        threads = [threading.Thread(target=self._fly, args=(i,), daemon=True,
                                    name=f"drone-{i}") for i in self.ids]
        for t in threads:
            t.start()
        assert self.launcher.wait_alive(self.ids, DEADLINE_S) == set()
        self.launcher.publish_control(ControlMessage(RUN, Command.START, -1, 0.0, time.time()))
        end = time.monotonic() + DEADLINE_S
        for t in threads:
            t.join(max(end - time.monotonic(), 0.0))
        assert not any(t.is_alive() for t in threads), "a drone never finished"
        self.launcher.close()
        return self.codes

    def states(self) -> np.ndarray:
        """``(rows, N, 12)`` every drone's logged states, as the launcher assembles them."""
        dt_log = self.s.log_every * self.s.dt_s
        return np.concatenate([Logs.load(self.out / "drones" / str(i), dt_log).state
                               for i in self.ids], axis=1)

    def events(self, drone_id: int) -> list[dict]:
        text = (self.out / "drones" / str(drone_id) / "events.jsonl").read_text()
        return [json.loads(line) for line in text.splitlines() if line]


def engine_with_losses(s: Scenario, losses: dict[int, int]) -> np.ndarray:
    """The in-process engine's ``(rows, N, 12)`` states when drone ``losses[tick]`` is
    lost on communication tick ``tick``: ``simulate``'s loop (``swarm.engine.sim``), the drone
    dropped from the graph (``References.lose``) and no longer stepped from then on."""
    drones, refs = DroneSet([s]), References(s)
    step, total, chunk = 0, s.steps, refs.chunk
    while step < total:
        lost = losses.get(step // chunk)
        if lost is not None and step % chunk == 0:
            index = s.drone_ids.index(lost)
            refs.lose(index)
            drones.halted[index] = True
        n = min(chunk, total - step)
        traj, mode, base = refs.rows(step, n, drones.exchanged())
        drones.advance(traj[None], mode, base)
        step += n
    return drones.logs.state


# ---------------------------------------------------------------------- the whole bus


def test_the_in_process_bus_has_every_method_of_the_bus_as_zenoh_has_it() -> None:
    from swarm.link.transport.zenoh_bus import ZenohBus  # (the class only: no session)

    names = [n for n, v in vars(Bus).items() if not n.startswith("_") and callable(v)]
    names += ["stats", "zid"]
    assert {"state_feed", "tick_feed", "publish_tick", "serve_files", "fetch"} <= set(names)
    for name in names:
        ours, theirs = getattr(InProcessBus, name), getattr(ZenohBus, name)
        if isinstance(theirs, property):
            assert isinstance(ours, property), name
            continue
        assert list(inspect.signature(ours).parameters) == list(
            inspect.signature(theirs).parameters), name
    assert isinstance(InProcessHub().bus(RUN), Bus)


def test_keys_match_as_zenoh_matches_them() -> None:
    addressed = "swarm/r/drone/*/state/$*_4_$*"
    assert key_matches(addressed, state_key("r", 1, to=(4, 12)))
    assert key_matches(addressed, state_key("r", 1, to=(3, 4)))
    assert not key_matches(addressed, state_key("r", 1, to=(14, 41)))
    assert not key_matches(addressed, state_key("r", 1))  # not addressed at all
    everything = "swarm/r/drone/*/state/**"
    assert key_matches(everything, state_key("r", 1))  # ** matches no chunk too
    assert key_matches(everything, state_key("r", 1, to=(2,)))
    assert not key_matches(everything, "swarm/r/drone/1/monitor")
    assert not key_matches("swarm/r/drone/*/state", "swarm/r/drone//state")  # * is non-empty
    assert key_matches("swarm/r/drone/2/logs/**", "swarm/r/drone/2/logs/file/state.npy")


def state(drone_id: int, tick: int = 0, flags: int = 0) -> StateMessage:
    return StateMessage(run_id=RUN, drone_id=drone_id, tick=tick, t=0.02 * tick,
                        state=np.full(12, float(drone_id)), disturbance=np.zeros(4),
                        reference=np.zeros(3), rotor_speed=np.full(4, 400.0), flags=flags)


def test_an_addressed_feed_filters_decodes_and_counts_on_the_readers_thread() -> None:
    hub = InProcessHub()
    a, b = hub.bus(RUN), hub.bus(RUN)
    inbox = StateInbox(feed=b.state_feed(for_id=4))
    for sender, to in ((1, (4, 1)), (2, (14, 41)), (3, ()), (5, None), (6, (4,))):
        a.publish_state(state(sender, tick=1), to=to)
    a.publish_raw(state_key(RUN, 7, to=(4,)), b"garbage")
    a.publish_raw(state_key(RUN, 8, to=(4,)), encode_state(state(9)))  # id disagrees
    assert b.stats.received == b.stats.malformed == 0  # queued, not yet decoded
    got = inbox.wait_for(1, {1, 6}, deadline_s=0.0)
    assert not got.missing and sorted(got.messages) == [1, 6]
    assert [inbox.latest(i) for i in (2, 3, 5, 9)] == [None] * 4
    assert (b.stats.received, b.stats.malformed) == (2, 2)
    b.publish_state(state(4, tick=1), to=(4,))  # its own: never comes back
    assert inbox.wait_for(1, {4}, deadline_s=0.0).missing == {4}


def test_a_feed_wait_times_out_wakes_early_and_ends_when_the_bus_closes() -> None:
    bus = InProcessHub().bus(RUN)
    inbox = StateInbox(feed=bus.state_feed())
    t0 = time.monotonic()
    assert inbox.wait_for(0, {1}, deadline_s=0.1).missing == {1}
    assert 0.1 <= time.monotonic() - t0 < 0.1 + 0.5
    threading.Timer(0.05, inbox.wake).start()
    t0 = time.monotonic()
    assert inbox.wait_for(0, {1}, deadline_s=DEADLINE_S).missing == {1}
    assert time.monotonic() - t0 < DEADLINE_S / 2
    bus.close()
    t0 = time.monotonic()
    assert inbox.wait_for(0, {1}, deadline_s=DEADLINE_S).missing == {1}  # closed: no hang
    assert time.monotonic() - t0 < DEADLINE_S / 2


def test_a_tick_feed_decodes_only_what_keep_keeps_on_the_readers_thread() -> None:
    hub = InProcessHub()
    relay, drone = hub.bus(RUN), hub.bus(RUN)
    asked_on: set[str] = set()

    def keep(drone_id: int, flags: int) -> bool:
        asked_on.add(threading.current_thread().name)
        return drone_id == 1 or bool(flags & Flags.STOPPING)

    inbox = StateInbox(feed=drone.tick_feed(keep=keep))
    payloads = [encode_state(m) for m in (state(1, 4), state(2, 4), state(3, 4, Flags.STOPPING))]
    publisher = threading.Thread(target=relay.publish_tick, args=(4, payloads), name="relay")
    publisher.start()
    publisher.join(DEADLINE_S)
    assert asked_on == set()  # the relay's thread only queued it
    assert not inbox.wait_for(4, {1, 3}, deadline_s=DEADLINE_S).missing
    assert inbox.latest(2) is None
    assert asked_on == {threading.current_thread().name}
    relay.publish_raw(tick_key(RUN), payloads[0])  # a state where a tick belongs
    inbox.poll()
    assert drone.stats.malformed == 1 and relay.stats.sent == 1


def test_liveliness_refuses_a_live_id_and_a_drone_on_it_exits_so(tmp_path: Path,
                                                                capsys) -> None:
    path, _ = scenario_file(tmp_path, 1.0)
    hub = InProcessHub()
    first = hub.bus(RUN)
    first.declare_alive(1)
    with pytest.raises(IdInUseError, match="drone 1"):
        first.declare_alive(1)  # its own, too
    opts = DroneOptions(scenario=path, drone_id=1, run_id=RUN, out=tmp_path, probe_s=0.0)
    with hub.bus(RUN) as second:
        assert main(opts, second) == EXIT_ID_IN_USE
        assert "drone 1" in capsys.readouterr().err
        assert second.alive_ids() == {1}
    first.close()
    with hub.bus(RUN) as third:  # the id is free again once its holder left
        third.declare_alive(1)
        assert third.alive_ids() == {1}


def test_served_logs_are_fetched_whole_through_the_hub(tmp_path: Path) -> None:
    hub = InProcessHub()
    drone, launcher = hub.bus(RUN), hub.bus(RUN)
    files = {"state.npy": bytes(range(256)) * 40, "events.jsonl": b'{"kind": "start"}\n'}
    bye = threading.Event()
    drone.serve_files(logs_key(RUN, 2), files, bye.set)
    assert launcher.fetch(f"{logs_key(RUN, 2)}/file/nothing", 0.1) is None
    assert fetch_logs(launcher, RUN, 2, tmp_path / "got", timeout_s=5.0) == "fetched"
    assert bye.is_set()
    assert {p.name: p.read_bytes() for p in (tmp_path / "got").iterdir()} == files
    drone.close()
    assert fetch_logs(launcher, RUN, 2, tmp_path / "again", timeout_s=0.2).startswith("missing")


# ---------------------------------------------------------------------- the protocol


@pytest.mark.parametrize("star", [False, True], ids=["mesh", "star"])
def test_lockstep_on_the_in_process_bus_equals_the_in_process_engine(tmp_path, star):
    path, s = scenario_file(tmp_path, 3.0)
    fleet = Fleet(path, s, tmp_path / "run", star=star)
    assert fleet.fly() == dict.fromkeys(s.drone_ids, EXIT_OK)
    ref = simulate(s).logs.state
    got = fleet.states()
    assert got.shape == ref.shape and np.isfinite(got).all()
    assert np.max(np.abs(got[..., 0:3] - ref[..., 0:3])) <= 1e-9
    if star:  # every tick went through the launcher's coordinator, as one message
        assert fleet.launcher.stats.sent >= s.steps // s.comm_every
    for i in s.drone_ids:
        done = json.loads((tmp_path / "run" / "drones" / str(i) / "done.json").read_text())
        assert done["ticks"] == s.steps // s.comm_every and done["exit_code"] == EXIT_OK
        assert done["bus"]["malformed"] == done["bus"]["foreign_run"] == 0
        assert done["bus"]["sent"] > done["ticks"] and done["bus"]["received"] > 0
        kinds = [e["kind"] for e in fleet.events(i)]
        assert kinds[0] == "start" and kinds[-1] == "stop" and "drone_lost" not in kinds


def test_engine_with_no_loss_is_simulate(tmp_path) -> None:
    # (so that the reference of the tests below is the engine, bit for bit)
    _, s = scenario_file(tmp_path, 1.0)
    np.testing.assert_array_equal(engine_with_losses(s, {}), simulate(s).logs.state)


def test_a_lost_follower_is_dropped_on_one_tick_and_the_run_equals_the_engine(tmp_path):
    path, s = scenario_file(tmp_path, 3.0)
    fleet = Fleet(path, s, tmp_path / "run", dies_at={2: LOSS_TICK})
    assert fleet.fly() == {0: EXIT_OK, 1: EXIT_OK, 2: "killed"}
    ref, got = engine_with_losses(s, {LOSS_TICK: 2}), fleet.states()
    assert np.max(np.abs(got[:, :2, 0:3] - ref[:, :2, 0:3])) <= 1e-9
    flown = LOSS_TICK * s.comm_every // s.log_every  # the rows drone 2 logged
    assert np.max(np.abs(got[:flown, 2, 0:3] - ref[:flown, 2, 0:3])) <= 1e-9
    assert not np.isfinite(got[flown:, 2]).any()
    # The engine without the loss is another run: the equality above says something.
    assert np.max(np.abs(simulate(s).logs.state[:, 1, 0:3] - got[:, 1, 0:3])) > 1e-6
    t_loss = LOSS_TICK * s.comm_every * s.dt_s
    lost = [e for e in fleet.events(1) if e["kind"] == "drone_lost"]
    assert [(e["drone_id"], e["t"]) for e in lost] == [(2, pytest.approx(t_loss))]


@pytest.mark.parametrize("edges", [None, ((1, 0), (2, 0))], ids=["triangle", "tree"])
def test_a_lost_leader_hands_over_on_one_tick_and_the_run_equals_the_engine(tmp_path, edges):
    # In the tree drone 2 reads only the leader until the loss; then it reads drone 1,
    # which must re-send it what it sent before to nobody.
    base = load_scenario(ROOT / "scenarios" / "triangle_wind.toml").formation
    tree = {} if edges is None else {"formation": replace(base, edges=edges)}
    path, s = scenario_file(tmp_path, 3.0, **tree)
    fleet = Fleet(path, s, tmp_path / "run", dies_at={0: LOSS_TICK})
    assert fleet.fly() == {0: "killed", 1: EXIT_OK, 2: EXIT_OK}
    ref, got = engine_with_losses(s, {LOSS_TICK: 0}), fleet.states()
    assert np.max(np.abs(got[:, 1:, 0:3] - ref[:, 1:, 0:3])) <= 1e-9
    assert np.max(np.abs(simulate(s).logs.state[:, 2, 0:3] - got[:, 2, 0:3])) > 1e-6
    t_loss = LOSS_TICK * s.comm_every * s.dt_s
    for i in (1, 2):
        changes = [e for e in fleet.events(i) if e["kind"] == "leader_change"]
        assert [(e["drone_id"], e["replaces"], e["t"]) for e in changes] == [
            (1, 0, pytest.approx(t_loss))]


@pytest.mark.parametrize("kind", [*kinds.BUILTIN, "plain_pd"])
def test_every_controller_kind_flies_the_same_in_lockstep_as_in_the_engine(tmp_path, kind):
    """Each kind (the built-in ones, and a user's plain-Python one from
    docs/user_controller.py) gives the engine's trajectory in a lock-step run."""
    kinds.load_module(str(ROOT / "docs" / "user_controller.py"))
    path, s = scenario_file(tmp_path, 2.0)
    path.write_text(scenario_to_toml(replace(s, controller=replace(s.controller, kind=kind))))
    s = load_scenario(path)
    fleet = Fleet(path, s, tmp_path / "run")
    assert fleet.fly() == dict.fromkeys(s.drone_ids, EXIT_OK)
    got, ref = fleet.states(), simulate(s).logs.state
    assert got.shape == ref.shape and np.isfinite(got).all()
    assert np.max(np.abs(got[..., 0:3] - ref[..., 0:3])) <= 1e-9


def test_the_leaders_detour_flies_the_same_in_lockstep_as_in_the_engine(tmp_path,
                                                                          monkeypatch):
    """The leader flies its detour; each follower drops the [leader] table before it
    builds its references (it follows the leader where it is): the run is the engine's."""
    told: dict[int, tuple] = {}
    real = agents.drone.References

    def spy(scenario: Scenario, coupling: str = "consensus", **more: object) -> References:
        told[threading.current_thread().name] = scenario.leader.detours
        return real(scenario, coupling, **more)

    monkeypatch.setattr(agents.drone, "References", spy)
    out = Detour(start_s=0.5, duration_s=1.5, offset_m=(0.0, 1.0, 0.3), ramp_s=0.5)
    path, s = scenario_file(tmp_path, 2.5, leader=Leader(detours=(out,)))
    fleet = Fleet(path, s, tmp_path / "run")
    assert fleet.fly() == dict.fromkeys(s.drone_ids, EXIT_OK)
    assert told == {"drone-0": (out,), "drone-1": (), "drone-2": ()}
    got, ref = fleet.states(), simulate(s).logs.state
    assert got.shape == ref.shape and np.isfinite(got).all()
    assert np.max(np.abs(got[..., 0:3] - ref[..., 0:3])) <= 1e-9
    # The followers went off the plan with their leader (the equality says something).
    plan = simulate(replace(s, leader=Leader())).logs.state
    assert np.max(np.abs(plan[:, 1:, 0:3] - got[:, 1:, 0:3])) > 0.3
