"""Who a session is, and what it may say: the files of a secure launch and the Zenoh
access control built from them.

Plain data, no :mod:`zenoh` and no :mod:`cryptography` (``swarm.link.certs`` writes the
files; ``swarm.link.transport.zenoh_bus.zenoh_config`` puts what is here into a Zenoh
config). Two ways to say who a session is:

* **TLS** (``--tls DIR``): ``swarm certs DIR`` writes a CA and one certificate per
  session, ``DIR/drone-<id>.pem`` with common name ``"<id>"``,
  ``DIR/shard-<ids>.pem`` with ``"shard-<ids>"`` for a process of several drones
  (``shard-0-5``) and ``DIR/launcher.pem`` with ``"launcher"`` (the launcher and the
  operator's tools: ``swarm steer``, ``swarm web``), each with its key (``.key``, mode
  0600). Every link is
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
``shard-``  put ``shard/<ids>/states`` and ``shard/<ids>/monitor`` (the key names
``<ids>``   its drones, and a receiver takes from it only their states), and for
            each of its drones the report, liveliness token and logs as a drone's;
            subscribe to ``shard/*/states``, ``ctl``, ``gate``, ``steer`` and
            ``tick``; watch and query ``alive/*``
launcher    put ``ctl``, ``gate``, ``steer`` and ``tick``; query ``drone/*/logs/**``;
            subscribe to ``drone/*/state/**``, ``drone/*/monitor``,
            ``drone/*/report`` and ``shard/*/monitor``; watch and query ``alive/*``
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
from collections.abc import Iterable
from pathlib import Path

from swarm.ranges import MAX_DRONE_ID, format_ids, parse_ids

LAUNCHER = "launcher"
"""The name (certificate common name, user name) of the launcher and of the operator's
tools (``swarm steer``, ``swarm web``)."""
CA_CERT = "ca.pem"
"""The CA's certificate in a ``--tls`` folder (its key, ``ca.key``, signs; no session
needs it)."""
CA_KEY = "ca.key"


SHARD = "shard-"
"""The prefix of a shard's name (and of its files' stem)."""


Who = int | tuple[int, ...] | None
"""Whom a session speaks for: a drone's id, a shard's drone ids (``swarm agent --ids``,
``swarm launch --processes``), or None for the launcher and the operator's tools."""


def subject_name(who: Who) -> str:
    """The name a session authenticates with: ``"<id>"`` for a drone,
    ``"shard-<ids>"`` for a shard (``shard-0-5``, ids as ``format_ids`` writes them),
    else :data:`LAUNCHER`."""
    if who is None:
        return LAUNCHER
    return f"{SHARD}{format_ids(who)}" if isinstance(who, tuple) else str(who)


def file_stem(who: Who) -> str:
    """``drone-<id>``, ``shard-<ids>`` or ``launcher``: the stem of a session's ``.pem``
    and ``.key``."""
    return f"drone-{who}" if isinstance(who, int) else subject_name(who)


def shard_of_name(name: str) -> tuple[int, ...] | None:
    """The drone ids of a shard's name (``shard-0-5``), None for any other name."""
    if not name.startswith(SHARD):
        return None
    try:
        ids = parse_ids(name[len(SHARD):])
    except ValueError:
        return None
    return ids if subject_name(ids) == name else None  # (one name a shard: 0-5, not 0-3,4-5)


def tls_files(tls_dir: str | Path, who: Who) -> tuple[Path, Path, Path]:
    """The CA certificate, the session's certificate and its key in ``tls_dir``.

    Raises:
        ValueError: one of them is missing (the message names it and the command that
            writes it).
    """
    folder = Path(tls_dir)
    files = (folder / CA_CERT, folder / f"{file_stem(who)}.pem",
             folder / f"{file_stem(who)}.key")
    flag = (f"--shards {format_ids(who)}" if isinstance(who, tuple)
            else "--drones IDS")
    for f in files:
        if not f.is_file():
            raise ValueError(f"--tls {tls_dir}: no {f.name} there (swarm certs {tls_dir} "
                             f"{flag} writes it)")
    return files


_DRONE_CERT = re.compile(r"drone-(\d+)\.pem")


def certified_ids(tls_dir: str | Path) -> tuple[int, ...]:
    """The drone ids that have a certificate (``drone-<id>.pem``) in ``tls_dir``: the
    names the access control knows. A machine that flies one drone needs every
    certificate (they are public) but only its own key."""
    ids = {int(m.group(1)) for p in Path(tls_dir).iterdir()
           if (m := _DRONE_CERT.fullmatch(p.name))}
    return tuple(sorted(i for i in ids if i <= MAX_DRONE_ID))


def certified_shards(tls_dir: str | Path) -> tuple[tuple[int, ...], ...]:
    """The shards that have a certificate (``shard-<ids>.pem``) in ``tls_dir``."""
    return tuple(sorted(ids for p in Path(tls_dir).glob(f"{SHARD}*.pem")
                        if (ids := shard_of_name(p.name[:-len(".pem")])) is not None))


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


def credentials(path: str | Path, who: Who) -> tuple[str, str]:
    """The user name and password of a session in a ``--auth`` file.

    Raises:
        ValueError: no line for it (the message names the file and the name).
    """
    name = subject_name(who)
    password = read_passwords(path).get(name)
    if password is None:
        raise ValueError(f"--auth {path}: no password for {name!r} (a line '{name}:...')")
    return name, password


def named_ids(names: Iterable[str]) -> tuple[tuple[int, ...], tuple[tuple[int, ...], ...]]:
    """The drones and the shards among ``names`` (a password file's): ``"<id>"`` and
    ``"shard-<ids>"``; other names (the launcher's) are neither."""
    names = list(names)
    drones = sorted(int(n) for n in names if n.isascii() and n.isdigit()
                    and int(n) <= MAX_DRONE_ID)
    shards = sorted(ids for n in names if (ids := shard_of_name(n)) is not None)
    return tuple(drones), tuple(shards)


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": keys}


def access_control(drone_ids: tuple[int, ...], by: str,
                   shards: tuple[tuple[int, ...], ...] = ()) -> dict:
    """Zenoh's ``access_control`` for a run of ``drone_ids`` and ``shards`` plus the
    launcher (see the module's table), every other name and message denied.

    Args:
        drone_ids: the drones the run may have, each in a process of its own.
        by: ``"cert_common_names"`` (``--tls``) or ``"usernames"`` (``--auth``).
        shards: the shards it may have, each a process of these drones.
    """
    rules, subjects, policies = [], [], []
    for who in [None, *drone_ids, *shards]:
        name = subject_name(who)
        if who is None:
            writes = {"put": ["swarm/*/ctl", "swarm/*/gate", "swarm/*/steer", "swarm/*/tick"],
                      "query": ["swarm/*/drone/*/logs/**"]}
            reads = ["swarm/*/drone/*/state/**", "swarm/*/drone/*/monitor",
                     "swarm/*/drone/*/report", "swarm/*/shard/*/monitor"]
        else:
            ids = who if isinstance(who, tuple) else (who,)
            own = [f"swarm/*/drone/{i}" for i in ids]
            writes = {"put": [f"{o}/report" for o in own],
                      "liveliness_token": [f"swarm/*/alive/{i}" for i in ids],
                      "declare_queryable": [f"{o}/logs/**" for o in own],
                      "reply": [f"{o}/logs/**" for o in own]}
            reads = ["swarm/*/ctl", "swarm/*/gate", "swarm/*/steer", "swarm/*/tick"]
            if isinstance(who, tuple):
                shard = f"swarm/*/shard/{format_ids(who)}"
                writes["put"] += [f"{shard}/states", f"{shard}/monitor"]
                reads.append("swarm/*/shard/*/states")
            else:
                writes["put"] += [f"{own[0]}/state/**", f"{own[0]}/monitor"]
                reads += [f"{own[0]}/state/**", f"swarm/*/drone/*/state/$*_{who}_$*"]
        rule_ids = []
        for message, keys in writes.items():
            rule_ids.append(f"{name}: {message}")
            rules.append(_rule(rule_ids[-1], "ingress", [message], keys))
        rule_ids.append(f"{name}: subscribe")
        rules.append(_rule(rule_ids[-1], "ingress", ["declare_subscriber"], reads))
        rule_ids.append(f"{name}: liveliness")
        rules.append(_rule(rule_ids[-1], "ingress",
                           ["declare_liveliness_subscriber", "liveliness_query"],
                           ["swarm/*/alive/*"]))
        rule_ids.append(f"{name}: egress")
        rules.append(_rule(rule_ids[-1], "egress", list(_MESSAGES), ["**"]))
        subjects.append({"id": name, by: [name]})
        policies.append({"rules": rule_ids, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
             "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
"""Every message kind Zenoh's access control filters."""
