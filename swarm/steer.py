"""Steer a running launch from Python: connect to its run id and send setpoints.

    from swarm.steer import Pilot

    with Pilot("triangle_wind-1a2b3c4d", connect="tcp/127.0.0.1:40113") as pilot:
        pilot.velocity(0, (1.0, 0.0, 0.0))   # drone 0 at 1 m/s along x
        pilot.position(0, (5.0, 2.0, 5.0))   # then to (5, 2, 5)

The launch prints its run id and hub. The setpoints go to the steered drone, which
checks them against its scenario (``leader.max_speed_mps``, ``leader.max_accel_mps2``,
``leader.steerable``: :mod:`swarm.steering`), applies each at its next tick, and logs it
in the run's ``steering.jsonl``; ``swarm run SCENARIO --steer`` that file replays the
run.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Self

from swarm.messages import SetpointKind, SteerMessage
from swarm.transport import Endpoints, ZenohBus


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
        """One setpoint for ``drone_id`` (see :class:`swarm.messages.SteerMessage`)."""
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

    def alive(self) -> set[int]:
        """The run's drones alive now."""
        return self.bus.alive_ids()

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
