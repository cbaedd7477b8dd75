"""Where a Zenoh session listens and connects, and who it is: :class:`Endpoints` and
the shared ``--listen/--connect/--config/--mode/--lease-ms/--tls/--auth`` flags.

Plain data and argparse only, no :mod:`zenoh`: the command line imports this at start,
and ``swarm run`` (the in-process engine) never loads Zenoh. The Zenoh config made of an
:class:`Endpoints` is ``swarm.link.transport.zenoh_bus.zenoh_config``.
"""

from __future__ import annotations

import argparse
import ipaddress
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
    tls_dir: str | None = None
    """A ``swarm certs`` folder: every link TLS with mutual authentication, this
    session's certificate the one of :attr:`drone_id`, and access control
    (``swarm.link.transport.security``). None: plain links."""
    auth_file: str | None = None
    """A ``<name>:<password>`` file: Zenoh's user/password authentication and access
    control by user name (``swarm.link.transport.security``). None: none."""
    drone_id: int | None = None
    """Who this session is, with :attr:`tls_dir` or :attr:`auth_file`: a drone's id, or
    None for the launcher (and the operator's tools)."""
    shard_ids: tuple[int, ...] = ()
    """Or a shard's drones (one process of several: ``swarm agent --ids``); it is then
    the shard, whatever :attr:`drone_id` says."""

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
        if self.tls_dir is not None and self.auth_file is not None:
            raise ValueError("--tls and --auth: choose one (TLS authenticates both sides "
                             "and encrypts; user/password neither encrypts nor names the "
                             "listening side)")
        if self.tls_dir is not None:
            for name in ("listen", "connect"):
                for ep in getattr(self, name):
                    if not ep.startswith("tls/"):
                        raise ValueError(f"--tls: {name} endpoints are tls/<host>:<port>, "
                                         f"got {ep!r}")

    @property
    def who(self) -> int | tuple[int, ...] | None:
        """Whom the session speaks for (``swarm.link.transport.security.Who``): the
        shard's ids, else the drone's id, else None (the launcher)."""
        return tuple(sorted(set(self.shard_ids))) if self.shard_ids else self.drone_id

    @property
    def protocol(self) -> str:
        """``"tls"`` with :attr:`tls_dir`, else ``"tcp"``: what a default endpoint uses."""
        return "tls" if self.tls_dir is not None else "tcp"


def free_tcp_endpoint(host: str = "127.0.0.1", protocol: str = "tcp") -> str:
    """A TCP endpoint on a port that is free now.

    The port is found by binding port 0 and closing the socket, so another process may
    take it before Zenoh binds it (rare; retry on failure).

    Args:
        host: the interface address.
        protocol: ``"tcp"``, or ``"tls"`` (TLS over that TCP port).

    Returns:
        ``"<protocol>/<host>:<port>"``.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"{protocol}/{host}:{port}"


_LOCAL_HOSTS = ("localhost", "ip6-localhost")


def plain_listen_warning(listen: tuple[str, ...], passwords: bool = False) -> str | None:
    """One line, if a session would listen without TLS on anything but loopback: who
    reaches it can join the run and publish in any drone's name (or, with
    ``passwords``, read everything the run says). None otherwise.

    Args:
        listen: the Zenoh listen endpoints (``<protocol>/<host>:<port>``).
        passwords: the session checks user names and passwords (``--auth``).
    """
    exposed = []
    for ep in listen:
        protocol, _, address = ep.partition("/")
        if protocol not in ("tcp", "udp", "ws"):
            continue  # (tls and quic authenticate; unix sockets stay on the machine)
        host = address.split("#")[0].rpartition(":")[0].strip("[]")
        try:
            local = ipaddress.ip_address(host).is_loopback
        except ValueError:
            local = host in _LOCAL_HOSTS
        if not local:
            exposed.append(ep)
    if not exposed:
        return None
    risk = ("the passwords keep others out, but anyone on the way reads the run" if passwords
            else "anyone who reaches it can join the run and publish in any drone's name")
    return (f"warning: listening on {', '.join(exposed)} without TLS: {risk} "
            "(--tls DIR: swarm certs)")


def add_endpoint_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the shared ``--listen/--connect/--config/--mode/--lease-ms/--tls/--auth``
    flags.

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
    group.add_argument(
        "--tls",
        dest="tls_dir",
        metavar="DIR",
        default=None,
        help="TLS with mutual authentication and access control, with the certificates "
             "of 'swarm certs DIR' (endpoints then tls/HOST:PORT)",
    )
    group.add_argument(
        "--auth",
        dest="auth_file",
        metavar="FILE",
        default=None,
        help="user/password authentication and access control, a name:password file "
             "(swarm launch writes one if FILE is missing; not encrypted: see --tls)",
    )


def endpoints_from_args(ns: argparse.Namespace) -> Endpoints:
    """The :class:`Endpoints` of flags added by :func:`add_endpoint_arguments`; the
    session is drone ``ns.id``'s where the command has ``--id`` (``swarm agent``), the
    shard ``ns.ids``'s where it has ``--ids`` (a shard's certificate or password then),
    else the launcher's.

    Raises:
        ValueError: ``--ids`` that do not parse (the message names the flag).
    """
    from swarm.ranges import parse_ids

    ids = getattr(ns, "ids", None)
    try:
        shard = () if ids is None else parse_ids(ids)
    except ValueError as exc:
        raise ValueError(f"--ids: {exc}") from None
    return Endpoints(
        listen=tuple(ns.listen or ()),
        connect=tuple(ns.connect or ()),
        config_path=ns.zenoh_config,
        mode=ns.mode,
        lease_ms=ns.lease_ms,
        tls_dir=ns.tls_dir,
        auth_file=ns.auth_file,
        drone_id=getattr(ns, "id", None),
        shard_ids=shard,
    )
