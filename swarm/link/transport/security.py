"""Who a session is, and what it may say: the files of a secure launch and the Zenoh
access control built from them.

Plain data, no :mod:`zenoh` and no :mod:`cryptography` (``swarm.link.certs`` writes the
files; ``swarm.link.transport.zenoh_bus.zenoh_config`` puts what is here into a Zenoh
config). Two ways to say who a session is:

* **TLS** (``--tls DIR``): ``swarm certs DIR`` writes a CA and one certificate per
  session, ``DIR/drone-<id>.pem`` with common name ``"<id>"`` and
  ``DIR/launcher.pem`` with ``"launcher"`` (the launcher and the operator's tools:
  ``swarm steer``, ``swarm web``), each with its key (``.key``, mode 0600). Every link is
  ``tls/...`` with mutual authentication: a session without a certificate of that CA
  cannot open one.
* **User and password** (``--auth FILE``): Zenoh's ``usrpwd`` authentication, ``FILE``
  a dictionary of ``<name>:<password>`` lines (the same names). It authenticates the
  connecting side only, and it does not encrypt: the launcher is then a Zenoh router,
  the only session that accepts links, and every drone is its client.

Access control (Zenoh's ``access_control``, :func:`access_control`): default deny;
each name may put only its own keys and subscribe only to what it reads
(``swarm.link.transport.keys`` has the layout), ``<run>`` free:

=========== ==================================================================
subject     ingress (what a node accepts from a link whose remote is it)
=========== ==================================================================
``"<id>"``  put ``drone/<id>/state/**``, ``drone/<id>/monitor`` and
            ``drone/<id>/report``; its liveliness
            token ``alive/<id>``; a queryable and replies on ``drone/<id>/logs/**``;
            subscribe to its own states, the states addressed to it, ``ctl``,
            ``gate``, ``steer`` and ``tick``; watch and query ``alive/*``
launcher    put ``ctl``, ``gate``, ``steer`` and ``tick``; query ``drone/*/logs/**``;
            subscribe to ``drone/*/state/**``, ``drone/*/monitor`` and
            ``drone/*/report``; watch and query
            ``alive/*``
=========== ==================================================================

Zenoh checks a message on the ingress and the egress of each node that carries the
config, against the name the *link* authenticated (``tests/test_tls.py`` checks what
follows on the installed Zenoh). In peer mode the drones link to each other directly
(gossip tells them where the others listen), so a state goes from its sender straight
to each receiver: every process carries the same access control, and the receiver's
ingress is where a lie in another drone's name is dropped. Egress is open towards every
known name (each receiver checks its own ingress). In password mode only the router
knows who a link is (the client side of Zenoh's ``usrpwd`` learns no name), so the
router alone carries it, and every message between drones passes through it.
"""

from __future__ import annotations

import re
from pathlib import Path

from swarm.ranges import MAX_DRONE_ID

LAUNCHER = "launcher"
"""The name (certificate common name, user name) of the launcher and of the operator's
tools (``swarm steer``, ``swarm web``)."""
CA_CERT = "ca.pem"
"""The CA's certificate in a ``--tls`` folder (its key, ``ca.key``, signs; no session
needs it)."""
CA_KEY = "ca.key"


def subject_name(drone_id: int | None) -> str:
    """The name a session authenticates with: ``"<id>"`` for a drone, else
    :data:`LAUNCHER`."""
    return LAUNCHER if drone_id is None else str(drone_id)


def file_stem(drone_id: int | None) -> str:
    """``drone-<id>`` or ``launcher``: the stem of a session's ``.pem`` and ``.key``."""
    return LAUNCHER if drone_id is None else f"drone-{drone_id}"


def tls_files(tls_dir: str | Path, drone_id: int | None) -> tuple[Path, Path, Path]:
    """The CA certificate, the session's certificate and its key in ``tls_dir``.

    Raises:
        ValueError: one of them is missing (the message names it).
    """
    folder = Path(tls_dir)
    files = (folder / CA_CERT, folder / f"{file_stem(drone_id)}.pem",
             folder / f"{file_stem(drone_id)}.key")
    for f in files:
        if not f.is_file():
            raise ValueError(f"--tls {tls_dir}: no {f.name} there (swarm certs {tls_dir} "
                             f"--drones IDS writes it)")
    return files


_DRONE_CERT = re.compile(r"drone-(\d+)\.pem")


def certified_ids(tls_dir: str | Path) -> tuple[int, ...]:
    """The drone ids that have a certificate (``drone-<id>.pem``) in ``tls_dir``: the
    names the access control knows. A machine that flies one drone needs every
    certificate (they are public) but only its own key."""
    ids = {int(m.group(1)) for p in Path(tls_dir).iterdir()
           if (m := _DRONE_CERT.fullmatch(p.name))}
    return tuple(sorted(i for i in ids if i <= MAX_DRONE_ID))


def read_passwords(path: str | Path) -> dict[str, str]:
    """A ``<name>:<password>`` dictionary file (Zenoh's ``dictionary_file`` format).

    Raises:
        ValueError: unreadable, or a line without ``:`` (the message names the line).
    """
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ValueError(f"--auth {path}: {exc.strerror}") from None
    out = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        name, sep, password = line.partition(":")
        if not sep or not name.strip() or not password.strip():
            raise ValueError(f"--auth {path}: line {n}: expected <name>:<password>")
        out[name.strip()] = password.strip()
    return out


def credentials(path: str | Path, drone_id: int | None) -> tuple[str, str]:
    """The user name and password of a session in a ``--auth`` file.

    Raises:
        ValueError: no line for it (the message names the file and the name).
    """
    name = subject_name(drone_id)
    password = read_passwords(path).get(name)
    if password is None:
        raise ValueError(f"--auth {path}: no password for {name!r} (a line '{name}:...')")
    return name, password


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": keys}


def access_control(drone_ids: tuple[int, ...], by: str) -> dict:
    """Zenoh's ``access_control`` for a run of ``drone_ids`` plus the launcher (see the
    module's table), every other name and message denied.

    Args:
        drone_ids: the drones the run may have.
        by: ``"cert_common_names"`` (``--tls``) or ``"usernames"`` (``--auth``).
    """
    rules, subjects, policies = [], [], []
    for name in [LAUNCHER, *map(str, drone_ids)]:
        if name == LAUNCHER:
            writes = {"put": ["swarm/*/ctl", "swarm/*/gate", "swarm/*/steer", "swarm/*/tick"],
                      "query": ["swarm/*/drone/*/logs/**"]}
            reads = ["swarm/*/drone/*/state/**", "swarm/*/drone/*/monitor",
                     "swarm/*/drone/*/report"]
        else:
            own = f"swarm/*/drone/{name}"
            writes = {"put": [f"{own}/state/**", f"{own}/monitor", f"{own}/report"],
                      "liveliness_token": [f"swarm/*/alive/{name}"],
                      "declare_queryable": [f"{own}/logs/**"], "reply": [f"{own}/logs/**"]}
            reads = [f"{own}/state/**", f"swarm/*/drone/*/state/$*_{name}_$*",
                     "swarm/*/ctl", "swarm/*/gate", "swarm/*/steer", "swarm/*/tick"]
        ids = []
        for message, keys in writes.items():
            ids.append(f"{name}: {message}")
            rules.append(_rule(ids[-1], "ingress", [message], keys))
        ids.append(f"{name}: subscribe")
        rules.append(_rule(ids[-1], "ingress", ["declare_subscriber"], reads))
        ids.append(f"{name}: liveliness")
        rules.append(_rule(ids[-1], "ingress",
                           ["declare_liveliness_subscriber", "liveliness_query"],
                           ["swarm/*/alive/*"]))
        ids.append(f"{name}: egress")
        rules.append(_rule(ids[-1], "egress", list(_MESSAGES), ["**"]))
        subjects.append({"id": name, by: [name]})
        policies.append({"rules": ids, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
             "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
"""Every message kind Zenoh's access control filters."""
