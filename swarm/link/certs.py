"""``swarm certs``: the files of a secure launch. A CA and one certificate per drone, per
shard (a process of several drones) and for the launcher (``--tls DIR``), and a password
dictionary (``--auth FILE``). Run again on a folder, it adds what is not there yet.

The names, the folder's layout and the access control they feed are
``swarm.link.transport.security``'s. The certificates are made with the
``cryptography`` package (the ``secure`` extra), nothing here by hand: ECDSA P-256
keys, SHA-256 signatures, a CA with ``BasicConstraints(ca=True, path_length=0)`` and
``KeyUsage`` to sign certificates only; each leaf signed by it, common name its
session's name, usable as TLS server and client both (``ExtendedKeyUsage``): in peer
mode every session accepts links as well as opening them. The private keys are written
at mode 0600 (PKCS#8 PEM, unencrypted: a drone process reads its own at start).
"""

from __future__ import annotations

import datetime
import os
import secrets
from collections.abc import Iterable, Sequence
from pathlib import Path

from swarm.link.transport.security import (
    CA_CERT,
    CA_KEY,
    file_stem,
    read_passwords,
    subject_name,
)

__all__ = ["PASSWORDS", "CertError", "write_certs", "write_passwords"]

CA_NAME = "ladrc-swarm CA"
"""The CA certificate's common name."""


class CertError(ValueError):
    """What ``swarm certs`` refuses (one line, naming the path)."""


def _write(path: Path, data: bytes, private: bool) -> None:
    """Write ``data`` to ``path``; a private file is created at 0600 (never readable by
    others, not even for a moment)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


PASSWORDS = "passwords.txt"
"""The ``--auth`` file ``swarm certs DIR --passwords`` writes in ``DIR``."""


def write_certs(folder: str | Path, drone_ids: Iterable[int] = (),
                shards: Iterable[Sequence[int]] = (), days: int = 365, force: bool = False,
                passwords: bool = False) -> list[Path]:
    """A certificate and key for the launcher, each of ``drone_ids`` and each shard of
    ``shards`` (a process of several drones: ``shard-<ids>``) in ``folder``, signed by
    its CA; with ``passwords`` also a line each in :data:`PASSWORDS` (see
    :func:`write_passwords`). Returns the files written.

    With no CA in ``folder`` (or with ``force``) a new CA is made first, and every
    certificate asked for is written anew. With a CA there, only the certificates that
    are not there yet are written, signed by it: the ones there are kept (the launcher's
    among them), so drones and shards can be added to a run's folder at any time.

    Raises:
        CertError: half a CA (its certificate without its key, or the other way) and
            not ``force``; nothing is written then.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder, drone_ids = Path(folder), sorted(set(drone_ids))
    groups = sorted({tuple(sorted(set(g))) for g in shards})
    there = [(folder / name).exists() for name in (CA_CERT, CA_KEY)]
    if any(there) and not all(there) and not force:
        have, lack = (CA_CERT, CA_KEY) if there[0] else (CA_KEY, CA_CERT)
        raise CertError(f"{folder / have}: a CA without its {lack}; --force makes a new "
                        "one (every certificate the old one signed stops working)")
    fresh = force or not any(there)
    folder.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM,
                                 serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    def name_of(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    written: list[Path] = []
    if fresh:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca = (x509.CertificateBuilder().subject_name(name_of(CA_NAME))
              .issuer_name(name_of(CA_NAME))
              .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
              .not_valid_before(start).not_valid_after(end)
              .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
              .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                           key_encipherment=False, data_encipherment=False,
                                           key_agreement=False, key_cert_sign=True,
                                           crl_sign=True, encipher_only=False,
                                           decipher_only=False), critical=True)
              .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                             critical=False)
              .sign(ca_key, hashes.SHA256()))
        written = [folder / CA_KEY, folder / CA_CERT]
        _write(written[0], key_pem(ca_key), private=True)
        _write(written[1], ca.public_bytes(serialization.Encoding.PEM), private=False)
    else:
        try:
            loaded = serialization.load_pem_private_key((folder / CA_KEY).read_bytes(), None)
            ca = x509.load_pem_x509_certificate((folder / CA_CERT).read_bytes())
        except (OSError, ValueError, TypeError) as exc:
            raise CertError(f"{folder / CA_KEY}: not a CA this can sign with ({exc})") from None
        if not isinstance(loaded, ec.EllipticCurvePrivateKey):
            raise CertError(f"{folder / CA_KEY}: not an EC key (swarm certs writes P-256)")
        if loaded.public_key() != ca.public_key():
            raise CertError(f"{folder / CA_KEY}: not the key of {folder / CA_CERT}")
        ca_key = loaded
        end = min(end, ca.not_valid_after_utc)  # (a leaf outliving its CA fails anyway)
    sessions: list[int | tuple[int, ...] | None] = [None, *drone_ids, *groups]
    for who in sessions:
        cn, stem = subject_name(who), file_stem(who)
        pem, key_file = folder / f"{stem}.pem", folder / f"{stem}.key"
        if not fresh and pem.exists() and key_file.exists():
            continue  # (signed by this CA already: kept)
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(name_of(cn)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                               critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, key_cert_sign=False,
                                             crl_sign=False, encipher_only=False,
                                             decipher_only=False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                # (webpki wants a subject alternative name; Zenoh checks none: the
                # sessions are told verify_name_on_connect false, see zenoh_config)
                .add_extension(x509.SubjectAlternativeName([x509.DNSName(
                    f"{stem.replace(',', '.')}.swarm")]), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write(key_file, key_pem(key), private=True)
        _write(pem, cert.public_bytes(serialization.Encoding.PEM), private=False)
        written += [key_file, pem]
    if passwords:
        path = folder / PASSWORDS
        if write_passwords(path, drone_ids, groups, force=force):
            written.append(path)
    return written


def write_passwords(path: str | Path, drone_ids: Iterable[int],
                    shards: Iterable[Sequence[int]] = (), force: bool = False) -> bool:
    """A ``--auth`` dictionary at ``path`` (mode 0600): one ``<name>:<password>`` line for
    the launcher, each of ``drone_ids`` and each shard of ``shards``, each password 128
    random bits. A file there keeps its lines, and gets one for each name it lacks
    (``force``: it is written anew). Returns whether anything was written."""
    path = Path(path)
    names = [subject_name(who) for who in [None, *sorted(set(drone_ids)),
                                           *sorted({tuple(sorted(set(g))) for g in shards})]]
    kept = "" if force or not path.exists() else path.read_text()
    if kept:
        try:
            have = read_passwords(path)
        except ValueError as exc:
            raise CertError(str(exc)) from None
        names = [n for n in names if n not in have]
        if not names:
            return False
        kept += "" if kept.endswith("\n") else "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    _write(path, (kept + "".join(f"{n}:{secrets.token_urlsafe(16)}\n" for n in names)).encode(),
           private=True)
    return True
