"""The interface of one drone process: its flags, shared by ``swarm agent`` and
``python -m agents.drone`` (what ``swarm launch`` starts per drone), and its exit codes,
which the launcher reads.

They live here, apart from ``swarm.cli``, so that the drone's entry point can parse them
without importing the command line (which imports the drone: a cycle), and the command
line can add them without importing the drone (the engine, the launcher) at start.
Nothing here imports Zenoh.
"""

from __future__ import annotations

import argparse
import enum

from swarm.control import kinds
from swarm.formation.consensus import COUPLINGS
from swarm.link.transport.config import add_endpoint_arguments

__all__ = ["DroneExit", "add_agent_arguments"]


class DroneExit(enum.IntEnum):
    """A drone process's exit codes (``agents/drone.py``), and what the launcher says."""

    OK = 0
    BAD_INPUT = 2  # the scenario or the id is unusable
    ID_IN_USE = 3  # another process flies this id
    STALLED = 4  # its neighbours went silent
    NO_START = 5  # no "start" came
    CRASHED = 6  # its plant left the flight envelope (swarm.model.envelope)


def add_agent_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the drone process's flags, the shared Zenoh endpoint flags included; read them
    back with ``agents.drone.options_from_args``.

    Args:
        parser: ``swarm agent``'s subparser, or ``python -m agents.drone``'s parser.
    """
    parser.add_argument("--scenario", required=True)
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", type=int, help="drone id in the scenario")
    who.add_argument("--ids", default=None, metavar="IDS",
                     help="a shard: these drones in this one process, e.g. 0-11 or 0,2,5-7 "
                          "(with a launch whose drones are in shards: --processes)")
    parser.add_argument("--run-id", required=True, help="the launch's run id (it prints it)")
    parser.add_argument("--out", default="runs/agent", help="where this drone writes its logs")
    parser.add_argument("--realtime", action="store_true")
    parser.add_argument("--controller", default=None,
                        help=f"controller kind: {', '.join(kinds.BUILTIN)} or a registered one")
    parser.add_argument("--controller-module", action="append", default=[], metavar="FILE",
                        help="a .py file (or module name) that registers controller kinds; "
                             "imported before the scenario is read")
    parser.add_argument("--coupling", choices=COUPLINGS, default="consensus")
    parser.add_argument("--stall-timeout", type=float, default=10.0, metavar="S")
    parser.add_argument("--probe", type=float, default=2.0, metavar="S",
                        help="listen S seconds for a drone already flying under this id first")
    parser.add_argument("--steer", default=None, metavar="FILE",
                        help="replay the setpoints of this steering.jsonl that are this "
                             "drone's, at their ticks (live setpoints are taken too)")
    parser.add_argument("--events", default=None, metavar="FILE",
                        help="fly the actions of this events.jsonl (a session's: losses, "
                             "gusts, shapes) at their ticks")
    parser.add_argument("--star", action="store_true",
                        help="take neighbours' states from the launcher's combined messages")
    parser.add_argument("--serve-logs", type=float, default=60.0, metavar="S",
                        help="after the run, serve this drone's logs to the launcher for up "
                             "to S seconds (0: not at all; the launcher's own drones: 0)")
    add_endpoint_arguments(parser)
