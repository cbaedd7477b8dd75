"""Secure launches: ``swarm certs``, TLS with mutual authentication, user/password, and
Zenoh's access control, on the installed Zenoh (loopback only).

The ``swarm certs`` tests are fast. The rest open real sessions and start real launches
(``network`` and ``slow``); they poll with deadlines: a thing that must not happen is
checked once a thing that must happen in the same window (a positive control) has.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from test_distributed import ROOT, Launch, _agent, scenario_file, wait_until

from swarm.cli import main as swarm_main
from swarm.engine.sim import simulate
from swarm.link.certs import PASSWORDS, CertError, write_certs, write_passwords
from swarm.link.launch import split_shards
from swarm.link.messages import StateMessage
from swarm.link.transport import Endpoints, ZenohBus, free_tcp_endpoint, zenoh_config
from swarm.link.transport.config import plain_listen_warning
from swarm.link.transport.security import (
    LAUNCHER,
    access_control,
    certified_ids,
    certified_shards,
    named_ids,
    read_passwords,
)
from swarm.ranges import format_ids, parse_ids
from swarm.scenario import load_scenario

DEADLINE_S = 30.0  # generous: the machine is shared with other launches


# ----------------------------------------------------------------------- swarm certs


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _cn(cert: x509.Certificate) -> str:
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def test_swarm_certs_writes_a_ca_and_one_certificate_a_drone_and_the_launcher(tmp_path):
    assert swarm_main(["certs", str(tmp_path / "pki"), "--drones", "0-2,5"]) == 0
    pki = tmp_path / "pki"
    ca = _cert(pki / "ca.pem")
    constraints = ca.extensions.get_extension_for_class(x509.BasicConstraints)
    assert constraints.critical and constraints.value.ca
    usage = ca.extensions.get_extension_for_class(x509.KeyUsage).value
    assert usage.key_cert_sign and usage.crl_sign and not usage.digital_signature
    ca.verify_directly_issued_by(ca)  # (self-signed)
    names = {"launcher": LAUNCHER, "drone-0": "0", "drone-1": "1", "drone-2": "2",
             "drone-5": "5"}
    for stem, cn in names.items():
        cert = _cert(pki / f"{stem}.pem")
        assert _cn(cert) == cn
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # signed by this CA (raises otherwise)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        usage = cert.extensions.get_extension_for_class(x509.KeyUsage).value
        assert usage.digital_signature and not usage.key_cert_sign
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
        key = (pki / f"{stem}.key").read_bytes()
        assert key.startswith(b"-----BEGIN PRIVATE KEY-----")
    for p in pki.iterdir():  # every private key 0600, every certificate readable
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode == (0o600 if p.suffix == ".key" else 0o644), (p.name, oct(mode))
    assert certified_ids(pki) == (0, 1, 2, 5)
    assert not (pki / PASSWORDS).exists()


def test_another_ca_signed_nothing_of_this_one(tmp_path):
    write_certs(tmp_path / "a", [3])
    write_certs(tmp_path / "b", [3])
    with pytest.raises(InvalidSignature):  # (both CAs have one name: the key tells)
        _cert(tmp_path / "b" / "drone-3.pem").verify_directly_issued_by(
            _cert(tmp_path / "a" / "ca.pem"))


def test_swarm_certs_adds_to_the_ca_there_and_replaces_it_only_when_forced(tmp_path, capsys):
    """A second run on a folder signs the new sessions with the CA there and keeps every
    file that was there, byte for byte; half a CA is refused in one line; --force makes a
    new CA and every certificate anew."""
    pki = tmp_path / "pki"
    write_certs(pki, [0])
    before = {p.name: p.read_bytes() for p in pki.iterdir()}
    assert swarm_main(["certs", str(pki), "--drones", "0-1", "--shards", "0-1", "2,4"]) == 0
    assert "3 certificates added, signed by the CA there" in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in pki.iterdir() if p.name in before} == before
    ca = _cert(pki / "ca.pem")
    for stem, cn in (("drone-1", "1"), ("shard-0-1", "shard-0-1"), ("shard-2,4", "shard-2,4")):
        cert = _cert(pki / f"{stem}.pem")
        cert.verify_directly_issued_by(ca)
        assert _cn(cert) == cn
        assert stat.S_IMODE((pki / f"{stem}.key").stat().st_mode) == 0o600
    assert certified_ids(pki) == (0, 1) and certified_shards(pki) == ((0, 1), (2, 4))
    write_certs(tmp_path / "other", [0])
    (pki / "ca.key").rename(tmp_path / "ca.key")
    (pki / "ca.key").write_bytes((tmp_path / "other" / "ca.key").read_bytes())
    with pytest.raises(CertError, match=r"ca\.key: not the key of .*ca\.pem"):
        write_certs(pki, [3])
    (pki / "ca.key").unlink()
    with pytest.raises(CertError, match=r"ca\.pem: a CA without its ca\.key"):
        write_certs(pki, [3])
    assert swarm_main(["certs", str(pki), "--drones", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(pki / "ca.pem") in err
    assert not (pki / "drone-3.pem").exists()
    assert swarm_main(["certs", str(pki), "--drones", "0-1", "--force"]) == 0
    assert (pki / "ca.pem").read_bytes() != before["ca.pem"]
    assert (pki / "drone-0.pem").read_bytes() != before["drone-0.pem"]
    _cert(pki / "drone-0.pem").verify_directly_issued_by(_cert(pki / "ca.pem"))
    assert swarm_main(["certs", str(pki)]) == 2
    assert "--drones IDS, --shards" in capsys.readouterr().err


def test_swarm_certs_passwords_are_one_line_a_name_at_0600(tmp_path):
    assert swarm_main(["certs", str(tmp_path), "--drones", "0,2", "--passwords"]) == 0
    path = tmp_path / PASSWORDS
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    words = read_passwords(path)
    assert set(words) == {LAUNCHER, "0", "2"}
    assert len(set(words.values())) == 3 and min(map(len, words.values())) >= 16
    assert write_passwords(path, [0]) is False  # (every name there: nothing written)
    assert write_passwords(path, [0, 3], [(0, 1, 2)]) is True
    more = read_passwords(path)
    assert set(more) == {LAUNCHER, "0", "2", "3", "shard-0-2"}
    assert {n: more[n] for n in words} == words  # (the passwords there are kept)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert named_ids(more) == ((0, 2, 3), ((0, 1, 2),))
    assert write_passwords(path, [0], force=True) and set(read_passwords(path)) == {LAUNCHER, "0"}


@pytest.mark.parametrize("seed", range(20))
def test_format_ids_is_the_shortest_text_parse_ids_reads_back(seed):
    rng = np.random.default_rng(seed)
    ids = tuple(int(i) for i in rng.choice(40, size=rng.integers(1, 20), replace=False))
    text = format_ids(ids)
    assert parse_ids(text) == tuple(sorted(ids))
    runs = 1 + int(np.sum(np.diff(sorted(ids)) > 1))
    assert text.count(",") == runs - 1  # (one part a run of consecutive ids)
    assert format_ids(range(3, 9)) == "3-8" and format_ids([5]) == "5"


def test_a_shard_key_names_its_drones_and_a_receiver_takes_only_theirs():
    """The key of the shard of 0-5 is .../shard/0-5/states; a bus drops (and counts) a
    combined message on it with a state of any other drone, as it drops a drone's state
    under another drone's key."""
    from swarm.link.messages import encode_state
    from swarm.link.transport import InProcessHub, shard_key, shard_members

    assert shard_key("r", (5, 0, 1, 2, 3, 4)) == "swarm/r/shard/0-5/states"
    assert shard_key("r", (0, 2), monitor=True) == "swarm/r/shard/0,2/monitor"
    assert shard_members("swarm/r/shard/0-2,7/states") == {0, 1, 2, 7}
    assert shard_members("swarm/r/shard/x/states") == frozenset()
    assert shard_members("swarm/r/drone/1/state") is None
    with pytest.raises(ValueError, match="at least one drone"):
        shard_key("r", ())
    hub = InProcessHub()
    with hub.bus("r") as a, hub.bus("r") as b:
        feed, heard = b.shard_feed(), []
        b.subscribe_monitor(heard.append)
        a.publish_shard((2, 3), 7, [encode_state(_state("r", 0, 7))])  # (a lie)
        a.publish_shard((2, 3), 7, [encode_state(_state("r", 0, 7))], monitor=True)
        a.publish_shard((2, 3), 7, [encode_state(_state("r", 2, 7)),
                                    encode_state(_state("r", 3, 7))])
        got = [m.drone_id for m, _ in feed.get(1.0)[0]]
        assert got == [2, 3] and heard == []
        assert b.stats.malformed == 2


@pytest.mark.parametrize(("text", "ids"), [
    ("0-11", tuple(range(12))), ("0,2,5-7", (0, 2, 5, 6, 7)), ("3", (3,)),
    (" 4 , 1-2 ", (1, 2, 4)), ("1-1,1", (1,))])
def test_drone_ranges(text, ids):
    assert parse_ids(text) == ids


@pytest.mark.parametrize("text", ["", "a", "3-1", "1-", "-2", "0-70000", "1,,2", "1.5"])
def test_bad_drone_ranges_are_refused(text):
    with pytest.raises(ValueError, match="expected"):
        parse_ids(text)


def test_zenoh_takes_the_secure_configs(tmp_path):
    """zenoh_config builds them, and Zenoh parses each (its ACL rules included)."""
    write_certs(tmp_path, [0, 1])
    drone = json.loads(zenoh_config(Endpoints(tls_dir=str(tmp_path), drone_id=1)).get_json(
        "transport/link/tls"))
    assert drone["enable_mtls"] is True and drone["verify_name_on_connect"] is False
    assert drone["listen_certificate"] == str((tmp_path / "drone-1.pem").resolve())
    assert drone["connect_private_key"] == str((tmp_path / "drone-1.key").resolve())
    acl = access_control((0, 1), "cert_common_names")
    assert acl["default_permission"] == "deny"
    assert [s["cert_common_names"] for s in acl["subjects"]] == [[LAUNCHER], ["0"], ["1"]]
    write_certs(tmp_path, shards=[(0, 1), (2, 5)])
    shard = zenoh_config(Endpoints(tls_dir=str(tmp_path), shard_ids=(1, 0)))
    assert json.loads(shard.get_json("transport/link/tls/listen_certificate")) == str(
        (tmp_path / "shard-0-1.pem").resolve())
    acl = json.loads(shard.get_json("access_control"))
    assert [s["cert_common_names"] for s in acl["subjects"]] == [
        [LAUNCHER], ["0"], ["1"], ["shard-0-1"], ["shard-2,5"]]
    puts = {r["id"]: r["key_exprs"] for r in acl["rules"]}
    assert puts["shard-2,5: put"] == ["swarm/*/drone/2/report", "swarm/*/drone/5/report",
                                      "swarm/*/shard/2,5/states", "swarm/*/shard/2,5/monitor"]
    assert puts["shard-2,5: liveliness_token"] == ["swarm/*/alive/2", "swarm/*/alive/5"]
    with pytest.raises(ValueError, match=r"no shard-0-2\.pem there \(swarm certs .* --shards 0-2"):
        zenoh_config(Endpoints(tls_dir=str(tmp_path), shard_ids=(0, 1, 2)))
    listen = zenoh_config(Endpoints(tls_dir=str(tmp_path))).get_json("listen/endpoints")
    assert json.loads(listen) == ["tls/127.0.0.1:0"]
    with pytest.raises(ValueError, match="tls/<host>:<port>"):
        Endpoints(tls_dir=str(tmp_path), listen=("tcp/127.0.0.1:0",))
    with pytest.raises(ValueError, match=r"no drone-7\.pem"):
        zenoh_config(Endpoints(tls_dir=str(tmp_path), drone_id=7))
    words = tmp_path / "words.txt"
    write_passwords(words, [0, 1])
    router = zenoh_config(Endpoints(auth_file=str(words)))
    assert json.loads(router.get_json("mode")) == "router"
    assert json.loads(router.get_json("transport/auth/usrpwd/dictionary_file")) == str(words)
    client = zenoh_config(Endpoints(auth_file=str(words), drone_id=0,
                                    connect=("tcp/127.0.0.1:7447",)))
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("transport/auth/usrpwd/user")) == "0"
    with pytest.raises(ValueError, match="no password for '5'"):
        zenoh_config(Endpoints(auth_file=str(words), drone_id=5))
    write_passwords(words, [], [(0, 1)])
    shard = zenoh_config(Endpoints(auth_file=str(words), shard_ids=(0, 1),
                                   connect=("tcp/127.0.0.1:7447",)))
    assert json.loads(shard.get_json("transport/auth/usrpwd/user")) == "shard-0-1"
    acl = json.loads(zenoh_config(Endpoints(auth_file=str(words))).get_json("access_control"))
    assert [s["usernames"] for s in acl["subjects"]] == [[LAUNCHER], ["0"], ["1"],
                                                         ["shard-0-1"]]


def _secure_commands() -> list[str]:
    """The ``swarm`` commands of the README's and the distributed page's shell blocks
    that make certificates or fly with ``--tls`` / ``--auth``."""
    found = []
    for page in (ROOT / "README.md", ROOT / "docs" / "distributed.md"):
        text = page.read_text().replace("\\\n", " ")
        for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
            for line in block.splitlines():
                for part in re.sub(r"\s#.*$", "", line).split("&&"):
                    part = re.sub(r"<[^>]*>", "X", part.strip())
                    if part.startswith("swarm ") and any(
                            w in part for w in ("swarm certs", "--tls", "--auth")):
                        found.append(part)
    return found


def test_the_documented_secure_commands_parse():
    from swarm.cli import build_parser
    from swarm.link.transport import endpoints_from_args

    commands = _secure_commands()
    kinds = {(c.split()[1], "--tls" in c, "--auth" in c) for c in commands}
    assert {("certs", False, False), ("launch", True, False), ("agent", True, False),
            ("launch", False, True), ("agent", False, True)} <= kinds, commands
    for command in commands:
        ns = build_parser().parse_args(shlex.split(command)[1:])  # (exits 2 if not)
        if ns.command != "certs":
            endpoints = endpoints_from_args(ns)  # (refuses a tcp/ endpoint with --tls)
            assert (endpoints.tls_dir, endpoints.auth_file) != (None, None), command


@pytest.mark.parametrize(("run_id", "flags", "said"), [
    ("r", ["--connect", "tcp/127.0.0.1:7447"], "tls/<host>:<port>"),
    ("r", [], r"no launcher\.pem there"),
    ("bad id!", [], "run id")])
def test_the_operator_tools_refuse_a_bad_secure_setup_in_one_line(tmp_path, capsys, run_id,
                                                                   flags, said):
    """``swarm web`` and ``swarm steer`` say what is wrong, no traceback, before any
    session opens (the folder has no launcher's certificate)."""
    pki = tmp_path / "pki"
    pki.mkdir()
    (pki / "ca.pem").write_text("")
    for argv in (["web", "--run-id", run_id, "--port", "0"], ["steer", run_id, "--drone", "0"]):
        argv += ["--tls", str(pki), *flags]
        assert swarm_main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and re.search(said, err), err


# ------------------------------------------------------------------- plain TCP warning


@pytest.mark.parametrize(("listen", "warns"), [
    (("tcp/127.0.0.1:0",), False), (("tcp/[::1]:7447",), False),
    (("tcp/localhost:7447",), False), (("tls/0.0.0.0:7447",), False),
    (("tcp/0.0.0.0:7447",), True), (("tcp/[::]:0",), True),
    (("tcp/127.0.0.1:0", "tcp/192.168.1.10:7447"), True), (("udp/10.0.0.2:7447",), True)])
def test_a_plain_listen_beyond_loopback_is_warned_of(listen, warns):
    line = plain_listen_warning(listen)
    assert (line is not None) == warns
    if warns:
        assert "\n" not in line and "without TLS" in line and "--tls" in line


@pytest.mark.network
def test_a_plain_session_listening_beyond_loopback_prints_one_warning_line(tmp_path):
    """A real session, in a process of its own: one line on stderr for tcp/0.0.0.0, none
    for loopback. (It opens and closes at once: nothing connects.)"""
    code = ("import sys\nfrom swarm.link.transport import Endpoints, ZenohBus\n"
            "ZenohBus('w', Endpoints(listen=(sys.argv[1],))).close()\n")
    for listen, lines in (("tcp/0.0.0.0:0", 1), ("tcp/127.0.0.1:0", 0)):
        p = subprocess.run([sys.executable, "-c", code, listen], capture_output=True,
                           text=True, timeout=60, cwd=ROOT)
        assert p.returncode == 0, p.stderr
        warned = [x for x in p.stderr.splitlines() if x.startswith("warning: listening on")]
        assert len(warned) == lines, p.stderr
        if lines:
            assert "tcp/0.0.0.0:0 without TLS" in warned[0]


# ------------------------------------------------------------ access control on Zenoh


def _state(run_id: str, drone_id: int, tick: int) -> StateMessage:
    return StateMessage(run_id, drone_id, tick, tick * 0.02, np.full(12, float(drone_id)),
                        np.zeros(4), np.zeros(3), np.full(4, 400.0))


def _sessions(kind: str, folder: Path):
    """A hub (the launcher's identity) and the endpoints of the session of ``who``: a
    drone's id (0 to 3) or a shard's ids ((0, 2) or (1, 3))."""
    shards = [(0, 2), (1, 3)]
    if kind == "tls":
        write_certs(folder, [0, 1, 2, 3], shards)
        hub = free_tcp_endpoint(protocol="tls")
        return (Endpoints(listen=(hub,), tls_dir=str(folder)),
                lambda who: Endpoints(connect=(hub,), tls_dir=str(folder),
                                      **_identity(who)))
    words = folder / "words.txt"
    write_passwords(words, [0, 1, 2, 3], shards)
    hub = free_tcp_endpoint()
    return (Endpoints(listen=(hub,), auth_file=str(words)),
            lambda who: Endpoints(connect=(hub,), auth_file=str(words), **_identity(who)))


def _identity(who: int | tuple[int, ...]) -> dict:
    return {"shard_ids": who} if isinstance(who, tuple) else {"drone_id": who}


@pytest.mark.network
@pytest.mark.parametrize("kind", ["tls", "auth"])
def test_a_drone_3_identity_cannot_publish_as_drone_1(tmp_path, kind):
    """Drone 3's identity puts drone 1's state and its own, one after the other, again
    and again: the receivers (drone 1's session, addressed, and the launcher's, which
    hears every state) get drone 3's and never drone 1's."""
    run = "acl"
    hub_ep, drone = _sessions(kind, tmp_path)
    with ZenohBus(run, hub_ep) as hub, ZenohBus(run, drone(1)) as one, \
            ZenohBus(run, drone(3)) as three:
        feed = one.state_feed(for_id=1)
        at_one: list[StateMessage] = []
        at_hub: list[StateMessage] = []
        hub.subscribe_states(at_hub.append)
        tick = 0

        def own_states_arrived() -> bool:
            nonlocal tick
            three.publish_state(_state(run, 1, tick), to=(1,))  # the lie first
            three.publish_state(_state(run, 3, tick), to=(1,))
            tick += 1
            at_one.extend(m for m, _ in feed.get(0.01)[0])
            return (sum(m.drone_id == 3 for m in at_one) >= 20
                    and sum(m.drone_id == 3 for m in at_hub) >= 20)

        wait_until(own_states_arrived, DEADLINE_S, "drone 3's own states")
        assert [m for m in at_one + at_hub if m.drone_id == 1] == []
        assert three.stats.sent >= 40 and one.stats.received >= 20


@pytest.mark.network
@pytest.mark.parametrize("kind", ["tls", "auth"])
def test_a_shard_identity_speaks_only_for_its_own_drones(tmp_path, kind):
    """The shard of drones 1 and 3 puts, again and again, drone 0's state on the shard of
    0 and 2's keys (access control drops it: not its key), then on its own keys (the
    receivers drop it: a drone its key does not name, counted), then its own drones'
    states. The shard of 0 and 2 and the launcher get drone 1's and 3's, never drone
    0's. (Shards of ids that are not consecutive: a comma in their keys and names.)"""
    from swarm.link.messages import encode_state

    run = "acl"
    hub_ep, session = _sessions(kind, tmp_path)
    with ZenohBus(run, hub_ep) as hub, ZenohBus(run, session((0, 2))) as mine, \
            ZenohBus(run, session((1, 3))) as rogue:
        feed = mine.shard_feed()
        at_mine: list[StateMessage] = []
        at_hub: list[StateMessage] = []
        hub.subscribe_monitor(at_hub.append)
        tick = 0

        def own_states_arrived() -> bool:
            nonlocal tick
            lie = [encode_state(_state(run, 0, tick))]
            own = [encode_state(_state(run, 1, tick)), encode_state(_state(run, 3, tick))]
            for key, states in (((0, 2), lie), ((1, 3), lie), ((1, 3), own)):
                rogue.publish_shard(key, tick, states)
                rogue.publish_shard(key, tick, states, monitor=True)
            tick += 1
            at_mine.extend(m for m, _ in feed.get(0.01)[0])
            return (sum(m.drone_id == 1 for m in at_mine) >= 20
                    and sum(m.drone_id == 1 for m in at_hub) >= 20)

        wait_until(own_states_arrived, DEADLINE_S, "the shard's own states")
        assert {m.drone_id for m in at_mine} == {m.drone_id for m in at_hub} == {1, 3}
        # (the lie on its own key went just before each of its own states, on one link)
        assert mine.stats.malformed >= 10 and hub.stats.malformed >= 10


@pytest.mark.network
def test_a_drone_reads_only_the_states_addressed_to_it(tmp_path):
    """Drone 1 sends to drone 2; drone 3's session subscribes to every state and hears
    none of it, while the launcher's does (it may read them all)."""
    run = "acl"
    hub_ep, drone = _sessions("tls", tmp_path)
    with ZenohBus(run, hub_ep) as hub, ZenohBus(run, drone(1)) as one, \
            ZenohBus(run, drone(2)) as two, ZenohBus(run, drone(3)) as three:
        at_hub: list[StateMessage] = []
        at_three: list[StateMessage] = []
        hub.subscribe_states(at_hub.append)
        three.subscribe_states(at_three.append)
        feed = two.state_feed(for_id=2)
        got: list[StateMessage] = []
        tick = 0

        def delivered() -> bool:
            nonlocal tick
            one.publish_state(_state(run, 1, tick), to=(2,))
            tick += 1
            got.extend(m for m, _ in feed.get(0.01)[0])
            return len(got) >= 20 and len(at_hub) >= 20

        wait_until(delivered, DEADLINE_S, "drone 1's states at drone 2 and the launcher")
        assert at_three == []


@pytest.mark.network
def test_the_receiver_enforces_so_every_process_carries_the_access_control(tmp_path):
    """Zenoh checks a message at the ingress of the node that has the config, against
    the name its link authenticated. A session with a valid certificate of drone 1 but
    its own Zenoh config (TLS, no access control) takes drone 3's lie in drone 1's name;
    the launcher's session, with it, drops the same lie in the same window."""
    run = "acl"
    hub_ep, drone = _sessions("tls", tmp_path)
    own = tmp_path / "own.json5"
    own.write_text(json.dumps({
        "listen": {"endpoints": ["tls/127.0.0.1:0"]},
        "connect": {"endpoints": list(hub_ep.listen)},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(tmp_path / "ca.pem"), "enable_mtls": True,
            "verify_name_on_connect": False,
            **{f"{side}_{what}": str(tmp_path / f"drone-1.{ext}")
               for side in ("listen", "connect")
               for what, ext in (("certificate", "pem"), ("private_key", "key"))}}}}}))
    with ZenohBus(run, hub_ep) as hub, ZenohBus(run, Endpoints(config_path=str(own))) as lax, \
            ZenohBus(run, drone(3)) as three:
        at_hub: list[StateMessage] = []
        at_lax: list[StateMessage] = []
        hub.subscribe_states(at_hub.append)
        feed = lax.state_feed(for_id=1)  # (drone 3's node lets drone 1 read only this)
        tick = 0

        def lie_taken() -> bool:
            nonlocal tick
            three.publish_state(_state(run, 1, tick), to=(1,))
            three.publish_state(_state(run, 3, tick), to=(1,))
            tick += 1
            at_lax.extend(m for m, _ in feed.get(0.01)[0])
            return (any(m.drone_id == 1 for m in at_lax)
                    and sum(m.drone_id == 3 for m in at_hub) >= 20)

        wait_until(lie_taken, DEADLINE_S, "the lie at the session without access control")
        assert [m for m in at_hub if m.drone_id == 1] == []


@pytest.mark.network
def test_a_router_does_not_run_on_the_one_thread_runtime_it_inherited():
    """A --auth launcher is a router: ZENOH_RUNTIME as a drone process sets it (and a
    launch's children inherit) would let it block on a full queue until the lease ran
    out (a stall at the first tick, seen here). A peer keeps it."""
    from swarm.link.transport import zenoh_bus

    code = ("import os, sys\nfrom swarm.link.transport import Endpoints, ZenohBus\n"
            "ZenohBus('r', Endpoints(mode=sys.argv[1], listen=('tcp/127.0.0.1:0',))).close()\n"
            "print(os.environ.get('ZENOH_RUNTIME'))\n")
    env = {**os.environ, "ZENOH_RUNTIME": zenoh_bus.ONE_THREAD_RUNTIME}
    for mode, kept in (("router", "None"), ("peer", zenoh_bus.ONE_THREAD_RUNTIME)):
        p = subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True,
                           timeout=60, cwd=ROOT, env=env)
        assert p.returncode == 0, p.stderr
        assert p.stdout.strip() == kept, mode


# ----------------------------------------------------------------------- launches


@pytest.fixture
def pki(tmp_path) -> Path:
    """Certificates for drones 0 to 3; the launches fly 0 to 2 (drone 3's is a valid
    certificate of the run's CA that flies nothing: an insider)."""
    write_certs(tmp_path / "pki", [0, 1, 2, 3])
    return tmp_path / "pki"


@pytest.mark.slow
@pytest.mark.network
def test_without_a_certificate_of_the_ca_nobody_joins_a_tls_launch(tmp_path, pki):
    """Sessions with no certificate, a certificate of another CA, or plain TCP to the
    TLS port hear nothing of a --tls launch and reach nobody, while in the same window
    an operator's session (the launcher's certificate) hears the drones and receives
    what drone 3's valid certificate publishes."""
    write_certs(tmp_path / "other", [3])
    path = scenario_file(tmp_path, 10.0)
    ids = set(load_scenario(path).drone_ids)
    launch = Launch(path, tmp_path / "run", "--tls", str(pki), "--realtime")
    assert launch.hub.startswith("tls/127.0.0.1:")
    run = launch.run_id
    outsiders = [Endpoints(connect=(launch.hub,)),
                 Endpoints(connect=(launch.hub.replace("tls/", "tcp/"),)),
                 Endpoints(connect=(launch.hub,), tls_dir=str(tmp_path / "other"), drone_id=3)]
    heard: list[list[StateMessage]] = [[] for _ in outsiders]
    with ZenohBus(run, Endpoints(connect=(launch.hub,), tls_dir=str(pki))) as operator, \
            ZenohBus(run, Endpoints(connect=(launch.hub,), tls_dir=str(pki),
                                    drone_id=3)) as insider:
        buses = [ZenohBus(run, ep) for ep in outsiders]
        try:
            for bus, got in zip(buses, heard, strict=True):
                bus.subscribe_monitor(got.append)
            seen: list[StateMessage] = []
            operator.subscribe_monitor(seen.append)
            tick = 0

            def operator_hears_all() -> bool:
                nonlocal tick
                for bus in buses:  # drone 3's monitor key, ticks from 100000: outsiders
                    bus.publish_monitor(_state(run, 3, 100000 + tick))
                insider.publish_monitor(_state(run, 3, tick))
                tick += 1
                return (operator.alive_ids() >= ids and sum(m.drone_id == 3 for m in seen) >= 20
                        and {m.drone_id for m in seen} >= ids)

            wait_until(operator_hears_all, DEADLINE_S, "the operator to hear every drone")
            assert [m.tick for m in seen if m.tick >= 100000] == []
            for bus, got in zip(buses, heard, strict=True):
                assert got == [] and bus.alive_ids() == set()
        finally:
            for bus in buses:
                bus.close()
    launch.finish()
    run_dir = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert run_dir["status"] == "completed"


@pytest.mark.slow
@pytest.mark.network
def test_a_rogue_with_a_valid_certificate_cannot_lie_in_the_leaders_name(tmp_path, pki):
    """tests/test_distributed.py -k rogue against a --tls launch, the rogue holding drone
    3's valid certificate: its states in the leader's name never arrive, so the run
    equals swarm run to 1e-9 m and no inbox refused anything."""
    from swarm.analysis.rundir import read_run

    path = scenario_file(tmp_path, 6.0)
    s = load_scenario(path)
    launch = Launch(path, tmp_path / "run", "--tls", str(pki))
    lead = s.formation.leader
    followers = tuple(d for d in s.drone_ids if d != lead)
    with ZenohBus(launch.run_id, Endpoints(connect=(launch.hub,), tls_dir=str(pki),
                                           drone_id=3)) as rogue:
        # (it is in the mesh: it hears the drones' liveliness)
        wait_until(lambda: rogue.alive_ids() >= set(s.drone_ids), 120.0, "the drones")
        x = np.zeros(12)
        x[0:3] = np.add(s.drones[s.leader_index].initial_position_m, [0.0, 3.0, 0.0])
        bursts = 0
        while launch.proc.poll() is None and bursts < 400:
            for tick in range(0, s.steps // s.comm_every, 2):
                rogue.publish_state(StateMessage(launch.run_id, lead, tick, tick / s.comm_hz,
                                                 x, np.zeros(4), x[0:3], np.full(4, 400.0),
                                                 flags=1), to=followers)
            bursts += 1
        assert bursts > 0 and rogue.stats.sent > 0
    launch.finish()
    run = read_run(tmp_path / "run")
    assert run.manifest["status"] == "completed"
    ref = simulate(s)
    assert run.arrays["state"].shape == ref.logs.state.shape
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    assert run.manifest["refused_states"] == {"conflicting": 0, "too_far_ahead": 0,
                                              "by_drone": {}}


@pytest.mark.slow
@pytest.mark.network
def test_the_secure_two_machine_recipe_on_loopback_is_whole(tmp_path, pki):
    """The README's secure recipe: drones 0 and 1 in the launch, drone 2 joining with
    'swarm agent --tls' from a folder with every certificate and only its own key; its
    logs come back over the access-controlled link (its queryable and replies, the
    launcher's queries), so the run equals swarm run."""
    from swarm.analysis.rundir import read_run

    path = scenario_file(tmp_path, 6.0)
    remote = tmp_path / "b-pki"
    remote.mkdir()
    for p in pki.iterdir():
        if p.suffix == ".pem" or p.name == "drone-2.key":
            (remote / p.name).write_bytes(p.read_bytes())
            (remote / p.name).chmod(p.stat().st_mode)
    launch = Launch(path, tmp_path / "run", "--local", "0,1", "--tls", str(pki))
    agent = _agent(path, launch, tmp_path / "remote", "--tls", str(remote))
    text = launch.finish()
    out, _ = agent.communicate(timeout=60)
    assert agent.returncode == 0, out
    run = read_run(tmp_path / "run")
    assert run.manifest["remote_logs"] == {"2": "fetched"}, text
    ref = simulate(load_scenario(path))
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9


@pytest.mark.slow
@pytest.mark.network
def test_a_password_launch_flies_and_a_wrong_password_cannot_connect(tmp_path):
    """--auth FILE with no FILE: the launcher writes a password for itself and each
    drone (0600), the drones fly on theirs, the run equals swarm run; a client with a
    wrong password, or a name the file lacks, cannot open a session to it."""
    from swarm.analysis.rundir import read_run

    path = scenario_file(tmp_path, 6.0)
    s = load_scenario(path)
    words = tmp_path / "words.txt"
    launch = Launch(path, tmp_path / "run", "--auth", str(words), "--realtime")
    assert stat.S_IMODE(words.stat().st_mode) == 0o600
    assert set(read_passwords(words)) == {LAUNCHER, *map(str, s.drone_ids)}
    wrong = tmp_path / "wrong.txt"
    wrong.write_text(f"{s.drone_ids[0]}:not-the-password\n{LAUNCHER}:nor-this\n")
    stranger = tmp_path / "stranger.txt"  # (a name the launcher's file lacks)
    stranger.write_text("9:whatever\n")
    with ZenohBus(launch.run_id, Endpoints(connect=(launch.hub,), auth_file=str(words))) as ok:
        wait_until(lambda: ok.alive_ids() >= set(s.drone_ids), 120.0, "the drones")
    for words_file, who in ((wrong, None), (wrong, s.drone_ids[0]), (stranger, 9)):
        with pytest.raises(ConnectionError, match="could not open a zenoh session"):
            ZenohBus(launch.run_id, Endpoints(connect=(launch.hub,), auth_file=str(words_file),
                                              drone_id=who))
    launch.finish()
    run = read_run(tmp_path / "run")
    assert run.manifest["status"] == "completed"


@pytest.mark.slow
@pytest.mark.network
def test_a_password_launch_in_lock_step_equals_swarm_run(tmp_path):
    from swarm.analysis.rundir import read_run

    path = scenario_file(tmp_path, 6.0)
    text = Launch(path, tmp_path / "run", "--auth", str(tmp_path / "words.txt")).finish()
    run, ref = read_run(tmp_path / "run"), simulate(load_scenario(path))
    assert run.manifest["status"] == "completed", text
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9


@pytest.mark.slow
def test_a_tls_launch_without_the_certificates_says_what_is_missing(tmp_path, pki):
    path = scenario_file(tmp_path, 2.0)
    (pki / "drone-1.key").unlink()
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "launch", str(path), "--tls",
                        str(pki), "--out", str(tmp_path / "run"), "--no-plots"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert p.returncode == 2, p.stdout + p.stderr
    assert "no drone-1.key there" in p.stderr


# ------------------------------------------------------------------- shards, secured


@pytest.mark.slow
@pytest.mark.network
def test_a_tls_launch_in_shards_with_a_remote_shard_equals_swarm_run(tmp_path):
    """The secure recipe with shards: drones 0 and 1 in one local shard process, drone
    2 a shard joining with 'swarm agent --ids 2 --tls' from a folder with every
    certificate and only its own key. Each flies on its shard's certificate, its logs
    come back over the access-controlled link, and the run equals swarm run."""
    from swarm.analysis.rundir import read_run

    pki = tmp_path / "pki"
    write_certs(pki, shards=[(0, 1), (2,)])
    path = scenario_file(tmp_path, 6.0)
    remote = tmp_path / "b-pki"
    remote.mkdir()
    for p in pki.iterdir():
        if p.suffix == ".pem" or p.name == "shard-2.key":
            (remote / p.name).write_bytes(p.read_bytes())
    launch = Launch(path, tmp_path / "run", "--local", "0,1", "--processes", "1",
                    "--tls", str(pki))
    agent = subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", "agent", "--scenario", str(path), "--ids", "2",
         "--run-id", launch.run_id, "--connect", launch.hub, "--out", str(tmp_path / "b"),
         "--tls", str(remote)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    text = launch.finish()
    out, _ = agent.communicate(timeout=60)
    assert agent.returncode == 0, out
    run = read_run(tmp_path / "run")
    assert run.manifest["remote_logs"] == {"2": "fetched"}, text
    assert run.manifest["shards"] == [[0, 1]]
    ref = simulate(load_scenario(path))
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9


@pytest.mark.slow
@pytest.mark.network
def test_a_password_launch_in_shards_writes_their_passwords_and_equals_swarm_run(tmp_path):
    from swarm.analysis.rundir import read_run

    path = scenario_file(tmp_path, 6.0)
    words = tmp_path / "words.txt"
    text = Launch(path, tmp_path / "run", "--processes", "2", "--auth", str(words)).finish()
    s = load_scenario(path)
    shards = split_shards(s.drone_ids, 2)
    assert set(read_passwords(words)) == {LAUNCHER, *map(str, s.drone_ids),
                                          *(f"shard-{format_ids(g)}" for g in shards)}
    run, ref = read_run(tmp_path / "run"), simulate(s)
    assert run.manifest["status"] == "completed", text
    assert run.manifest["shards"] == [list(g) for g in shards]
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9


def test_a_tls_launch_in_shards_names_every_shard_certificate_it_lacks(tmp_path, pki):
    """Before anything starts (no run directory): the command that adds them all."""
    from swarm.link.launch import LaunchError, LaunchOptions, launch

    path = scenario_file(tmp_path, 1.0)
    with pytest.raises(LaunchError, match=re.escape(f"swarm certs {pki} --shards 0-1 2 adds")):
        launch(LaunchOptions(scenario=path, out=tmp_path / "run", processes=2,
                             endpoints=Endpoints(tls_dir=str(pki))))
    assert not (tmp_path / "run").exists()
    write_certs(pki, shards=[(0, 1), (2,)])
    (pki / "shard-2.key").unlink()
    with pytest.raises(LaunchError, match=r"no shard-2\.key there"):
        launch(LaunchOptions(scenario=path, out=tmp_path / "run", processes=2,
                             endpoints=Endpoints(tls_dir=str(pki))))
