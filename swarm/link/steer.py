"""Steer a running launch from Python: connect to its run id and send setpoints.

    from swarm.link.steer import Pilot

    with Pilot("triangle_wind-1a2b3c4d", connect="tcp/127.0.0.1:40113") as pilot:
        pilot.velocity(0, (1.0, 0.0, 0.0))   # drone 0 at 1 m/s along x
        pilot.position(0, (5.0, 2.0, 5.0))   # then to (5, 2, 5)

The launch prints its run id and hub. The setpoints go to the steered drone, which
checks them against its scenario (``leader.max_speed_mps``, ``leader.max_accel_mps2``,
``leader.steerable``: :mod:`swarm.formation.steering`), applies each at its next tick, and logs it
in the run's ``steering.jsonl``; ``swarm run SCENARIO --steer`` that file replays the
run.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Self

from swarm.link.messages import Flags, StateMessage, SteerMessage
from swarm.link.transport import Endpoints, ZenohBus
from swarm.setpoints import SetpointKind


class Pilot:
    """A connection to one run that sends it setpoints.

    Args:
        run_id: the launch's run id.
        connect: its hub (``tcp/HOST:PORT``, as the launch prints it).
        endpoints: or the endpoints in full (TLS, a config file), instead of ``connect``.
        timeout_s: how long to wait for a drone of the run to be alive [s].

    Raises:
        LookupError: no drone of that run was alive there within ``timeout_s``.
    """

    def __init__(self, run_id: str, connect: str | None = None,
                 endpoints: Endpoints | None = None, timeout_s: float = 10.0) -> None:
        ends = endpoints or Endpoints(connect=(connect,) if connect else ())
        self.bus = ZenohBus(run_id, ends)
        self.run_id, self.seq = run_id, 0
        end = time.monotonic() + timeout_s
        while not self.bus.alive_ids() and time.monotonic() < end:
            time.sleep(0.02)  # (polling the bus's liveliness view)
        if not self.bus.alive_ids():
            self.bus.close()
            raise LookupError(f"no drone of run {run_id!r} is alive at {ends} "
                              f"(waited {timeout_s:g} s)")

    def send(self, drone_id: int, kind: SetpointKind, value: Iterable[float]) -> None:
        """One setpoint for ``drone_id`` (see :class:`swarm.link.messages.SteerMessage`)."""
        x, y, z = (float(v) for v in value)
        self.seq += 1
        self.bus.publish_steer(SteerMessage(self.run_id, drone_id, kind, (x, y, z),
                                            self.seq, time.time()))

    def position(self, drone_id: int, xyz: Iterable[float]) -> None:
        """Send ``drone_id`` to the world position ``xyz`` [m]."""
        self.send(drone_id, SetpointKind.POSITION, xyz)

    def velocity(self, drone_id: int, vxyz: Iterable[float]) -> None:
        """Fly ``drone_id`` at the world velocity ``vxyz`` [m/s]."""
        self.send(drone_id, SetpointKind.VELOCITY, vxyz)

    def leader(self, timeout_s: float = 5.0) -> int:
        """The drone whose states say it leads (the ``LEADER`` flag).

        Raises:
            LookupError: none heard within ``timeout_s`` [s].
        """
        found: list[int] = []
        self.bus.subscribe_states(lambda m: found.append(m.drone_id)
                                  if m.flags & Flags.LEADER else None)
        self.bus.subscribe_monitor(lambda m: found.append(m.drone_id)
                                   if m.flags & Flags.LEADER else None)
        end = time.monotonic() + timeout_s
        while not found and time.monotonic() < end:
            time.sleep(0.02)  # (polling what the subscribers heard)
        if not found:
            raise LookupError(f"run {self.run_id!r}: heard no leader within {timeout_s:g} s")
        return found[-1]

    def alive(self) -> set[int]:
        """The run's drones alive now."""
        return self.bus.alive_ids()

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------ the terminal's keys

STEP_MPS = 0.5
"""How much one key press changes the velocity setpoint [m/s]."""

KEYS: dict[str, tuple[float, float, float]] = {
    "KEY_UP": (1, 0, 0), "w": (1, 0, 0), "KEY_DOWN": (-1, 0, 0), "s": (-1, 0, 0),
    "KEY_LEFT": (0, 1, 0), "a": (0, 1, 0), "KEY_RIGHT": (0, -1, 0), "d": (0, -1, 0),
    "r": (0, 0, 1), "KEY_PPAGE": (0, 0, 1), "f": (0, 0, -1), "KEY_NPAGE": (0, 0, -1),
}
"""Key -> the direction it adds to the velocity setpoint (world x forward, y left, z up)."""

HELP = ("arrows or WASD: x and y; R / F (or PgUp / PgDn): up and down; "
        "space: stop; q: quit")


def after_key(velocity: tuple[float, float, float], key: str,
              step: float = STEP_MPS) -> tuple[float, float, float] | None:
    """The velocity setpoint [m/s] after ``key`` (curses' name of it): changed by ``step``
    along the key's direction, zero for space, the same for a key that means nothing,
    None for ``q`` (quit)."""
    if key in ("q", "Q"):
        return None
    if key == " ":
        return (0.0, 0.0, 0.0)
    d = KEYS.get(key)
    if d is None:
        return velocity
    return (velocity[0] + step * d[0], velocity[1] + step * d[1], velocity[2] + step * d[2])


def screen(run_id: str, drone_id: int, velocity: tuple[float, float, float],
           state: StateMessage | None, sent: int) -> list[str]:
    """The terminal's lines: the run, the setpoint, the drone's last state heard."""
    lines = [f"swarm steer: run {run_id}, drone {drone_id}", HELP, "",
             "velocity setpoint [m/s]  " + "  ".join(f"{v:+6.2f}" for v in velocity)
             + f"   ({sent} sent)"]
    if state is None:
        lines.append("drone: not heard yet")
    else:
        p, v = state.state[0:3], state.state[3:6]
        lines += [f"t = {state.t:8.2f} s (tick {state.tick})",
                  "position [m]             " + "  ".join(f"{x:+6.2f}" for x in p),
                  "velocity [m/s]           " + "  ".join(f"{x:+6.2f}" for x in v)]
    return lines


def terminal(run_id: str, drone_id: int | None = None, connect: str | None = None,
             endpoints: Endpoints | None = None, step: float = STEP_MPS,
             timeout_s: float = 10.0) -> int:
    """``swarm steer``: steer ``drone_id`` (default: the leader) of a run from the
    keyboard (curses); returns how many setpoints were sent."""
    import curses

    heard: list[StateMessage] = []
    with Pilot(run_id, connect, endpoints, timeout_s) as pilot:
        drone_id = pilot.leader(timeout_s) if drone_id is None else drone_id
        pilot.bus.subscribe_states(lambda m: heard.append(m), sender=drone_id)
        pilot.bus.subscribe_monitor(lambda m: heard.append(m) if m.drone_id == drone_id
                                    else None)

        def loop(win: curses.window) -> None:
            win.timeout(100)  # [ms]: the drone's state is redrawn ten times a second
            velocity: tuple[float, float, float] | None = (0.0, 0.0, 0.0)
            while velocity is not None:
                win.erase()
                last = max(heard[-50:], key=lambda m: m.tick) if heard else None
                del heard[:-50]
                for row, line in enumerate(screen(run_id, drone_id, velocity, last,
                                                  pilot.seq)):
                    win.addnstr(row, 0, line, max(1, win.getmaxyx()[1] - 1))
                win.refresh()
                try:
                    key = win.getkey()
                except curses.error:  # (no key within the timeout)
                    continue
                new = after_key(velocity, key, step)
                if new is not None and new != velocity:
                    pilot.velocity(drone_id, new)
                velocity = new

        curses.wrapper(loop)
        return pilot.seq
