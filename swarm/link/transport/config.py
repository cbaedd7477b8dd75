"""Where a Zenoh session listens and connects: :class:`Endpoints` and the shared
``--listen/--connect/--config/--mode/--lease-ms`` flags.

Plain data and argparse only, no :mod:`zenoh`: the command line imports this at start,
and ``swarm run`` (the in-process engine) never loads Zenoh. The Zenoh config made of an
:class:`Endpoints` is ``swarm.link.transport.zenoh_bus.zenoh_config``.
"""

from __future__ import annotations

import argparse
import socket
from dataclasses import dataclass

MODES = ("peer", "client", "router")
DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:0"
"""A peer given no listen endpoint listens here: loopback, a port the OS picks."""
DEFAULT_ROUTER_LISTEN = "tcp/127.0.0.1:7447"
"""A router given no listen endpoint listens on Zenoh's usual port, loopback only."""


@dataclass(frozen=True)
class Endpoints:
    """Where a session listens and what it connects to.

    Endpoints are Zenoh locators, ``<protocol>/<address>``, e.g. ``tcp/127.0.0.1:7447``.
    """

    listen: tuple[str, ...] = ()
    """Listen endpoints; empty means loopback only (see ``zenoh_config``)."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (a hub peer or a router)."""
    config_path: str | None = None
    """A Zenoh JSON5 config file, applied first; the fields here override it."""
    mode: str | None = None
    """``"peer"``, ``"client"`` or ``"router"``; None: the file's mode, else peer."""
    lease_ms: int | None = None
    """``transport/link/tx/lease`` [ms]: how soon a hung (not dead) peer is declared
    gone; Zenoh's default is 10000. A killed process is seen at once (socket closed)."""

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            value = getattr(self, name)
            value = (value,) if isinstance(value, str) else tuple(value)
            for ep in value:
                if not isinstance(ep, str) or "/" not in ep:
                    raise ValueError(
                        f"{name}: endpoints look like 'tcp/127.0.0.1:7447', got {ep!r}"
                    )
            object.__setattr__(self, name, value)
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if self.lease_ms is not None and (
            isinstance(self.lease_ms, bool)
            or not isinstance(self.lease_ms, int)
            or self.lease_ms <= 0
        ):
            raise ValueError(f"lease_ms: expected a positive int, got {self.lease_ms!r}")


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A TCP endpoint on a port that is free now.

    The port is found by binding port 0 and closing the socket, so another process may
    take it before Zenoh binds it (rare; retry on failure).

    Args:
        host: the interface address.

    Returns:
        ``"tcp/<host>:<port>"``.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"


def add_endpoint_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the shared ``--listen/--connect/--config/--mode/--lease-ms`` flags.

    Args:
        parser: the command's parser (or an argument group's parent parser).
    """
    group = parser.add_argument_group("zenoh transport")
    group.add_argument(
        "--listen",
        "-l",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help="listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; default: loopback only)",
    )
    group.add_argument(
        "--connect",
        "-e",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    group.add_argument(
        "--config",
        dest="zenoh_config",
        metavar="PATH",
        default=None,
        help="zenoh JSON5 config file, applied before the flags above",
    )
    group.add_argument(
        "--mode", choices=MODES, default=None, help="zenoh session mode (default: peer)"
    )
    group.add_argument(
        "--lease-ms",
        type=int,
        default=None,
        metavar="MS",
        help="declare a silent peer gone after MS milliseconds (zenoh default 10000)",
    )


def endpoints_from_args(ns: argparse.Namespace) -> Endpoints:
    """The :class:`Endpoints` of flags added by :func:`add_endpoint_arguments`."""
    return Endpoints(
        listen=tuple(ns.listen or ()),
        connect=tuple(ns.connect or ()),
        config_path=ns.zenoh_config,
        mode=ns.mode,
        lease_ms=ns.lease_ms,
    )
