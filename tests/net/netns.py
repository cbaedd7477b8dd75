"""Network namespaces for the fault tests: one namespace per node, each joined to the
root namespace by its own veth pair, and nothing else.

::

    root namespace                         namespace <tag>n<k>
    veth r<tag><k>  10.<a>.<k>.1/24  ----  veth n<tag><k>  10.<a>.<k>.2/24

No namespace has a route to another: each reaches only the root end of its own veth,
so whatever crosses between two of them goes through a process in the root namespace
(the relay of :mod:`net.relay`, which listens on the root ends). A partition is a veth
set down (:meth:`Star.set_link`): the kernel drops what crosses it, TCP retransmits,
and nothing is lost once it is up again.

Needs root and ``ip`` (iproute2); :func:`unavailable` says why not, for a skip. The
names carry a random tag, and the second octet is picked free, so two test runs on one
machine never meet; :meth:`Star.close` deletes every namespace and link it made (a
namespace's deletion takes its veth, and the veth's root end, with it).
"""

from __future__ import annotations

import ipaddress
import os
import secrets
import shutil
import subprocess


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or None when they can (one is made and
    deleted to find out)."""
    if shutil.which("ip") is None:
        return "no 'ip' command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    name = f"swprobe{secrets.token_hex(3)}"
    made = _ip("netns", "add", name, check=False)
    if made.returncode != 0:
        return f"'ip netns add' failed: {made.stderr.strip()}"
    _ip("netns", "del", name, check=False)
    return None


def _free_octet() -> int:
    """A second octet ``a`` with no address of 10.a.0.0/16 on the root namespace."""
    used = _ip("-4", "-o", "addr").stdout
    for _ in range(100):
        a = 64 + secrets.randbelow(190)
        net = ipaddress.ip_network(f"10.{a}.0.0/16")
        if not any(ipaddress.ip_address(w.split("/")[0]) in net
                   for w in used.split() if w.count(".") == 3 and "/" in w):
            return a
    raise RuntimeError("no free 10.x.0.0/16 on this machine")


class Star:
    """``n`` namespaces, node ``k`` at :meth:`addr` ``(k)``, its root end at
    :meth:`gateway` ``(k)``. A context manager: deleted on exit, also after a failure.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.tag = secrets.token_hex(2)
        self.octet = _free_octet()
        self.names = [f"sw{self.tag}n{k}" for k in range(n)]
        self._made: list[str] = []

    def __enter__(self) -> Star:
        try:
            for k, ns in enumerate(self.names):
                root_end, ns_end = f"r{self.tag}{k}", f"n{self.tag}{k}"
                _ip("netns", "add", ns)
                self._made.append(ns)
                _ip("link", "add", root_end, "type", "veth", "peer", "name", ns_end)
                _ip("link", "set", ns_end, "netns", ns)
                _ip("addr", "add", f"{self.gateway(k)}/24", "dev", root_end)
                _ip("link", "set", root_end, "up")
                _ip("-n", ns, "addr", "add", f"{self.addr(k)}/24", "dev", ns_end)
                _ip("-n", ns, "link", "set", ns_end, "up")
                _ip("-n", ns, "link", "set", "lo", "up")
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for k, ns in enumerate(self._made):
            _ip("netns", "del", ns, check=False)
            _ip("link", "del", f"r{self.tag}{k}", check=False)  # (gone with it, normally)
        self._made = []

    def addr(self, k: int) -> str:
        """Node ``k``'s address, inside its namespace."""
        return f"10.{self.octet}.{k}.2"

    def gateway(self, k: int) -> str:
        """The root end of node ``k``'s veth: where a relay for it listens."""
        return f"10.{self.octet}.{k}.1"

    def exec(self, k: int, cmd: list[str]) -> list[str]:
        """``cmd`` run inside node ``k``'s namespace."""
        return ["ip", "netns", "exec", self.names[k], *cmd]

    def set_link(self, k: int, up: bool) -> None:
        """Node ``k``'s link up, or down (a partition: both ways, nothing crosses)."""
        _ip("link", "set", f"r{self.tag}{k}", "up" if up else "down")
