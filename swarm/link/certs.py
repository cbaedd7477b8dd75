"""``swarm certs``: the files of a secure launch. A CA and one certificate per drone and
for the launcher (``--tls DIR``), and a password dictionary (``--auth FILE``).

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
from collections.abc import Iterable
from pathlib import Path

from swarm.link.transport.security import (
    CA_CERT,
    CA_KEY,
    LAUNCHER,
    file_stem,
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


def write_certs(folder: str | Path, drone_ids: Iterable[int], days: int = 365,
                force: bool = False, passwords: bool = False) -> list[Path]:
    """A new CA in ``folder`` and a certificate and key for the launcher and each of
    ``drone_ids`` (with ``passwords`` also :data:`PASSWORDS`, see
    :func:`write_passwords`); returns the files written.

    Raises:
        CertError: ``folder`` already has a CA (or that password file) and ``force`` is
            False; nothing is written then.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder = Path(folder)
    for name in (CA_CERT, CA_KEY):
        if (folder / name).exists() and not force:
            raise CertError(f"{folder / name}: a CA is there already; --force makes a new "
                            "one (every certificate it signed stops working)")
    if passwords and (folder / PASSWORDS).exists() and not force:
        raise CertError(f"{folder / PASSWORDS}: exists already; --force writes new passwords")
    folder.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM,
                                 serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    def name_of(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name_of(CA_NAME)).issuer_name(name_of(CA_NAME))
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
    for who in [None, *sorted(set(drone_ids))]:
        key = ec.generate_private_key(ec.SECP256R1())
        cn, stem = subject_name(who), file_stem(who)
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
                .add_extension(x509.SubjectAlternativeName([x509.DNSName(f"{stem}.swarm")]),
                               critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        pem, key_file = folder / f"{stem}.pem", folder / f"{stem}.key"
        _write(key_file, key_pem(key), private=True)
        _write(pem, cert.public_bytes(serialization.Encoding.PEM), private=False)
        written += [key_file, pem]
    if passwords:
        written.append(write_passwords(folder / PASSWORDS, drone_ids, force=True))
    return written


def write_passwords(path: str | Path, drone_ids: Iterable[int], force: bool = False) -> Path:
    """A ``--auth`` dictionary at ``path`` (mode 0600): one ``<name>:<password>`` line for
    the launcher and for each of ``drone_ids``, each password 128 random bits.

    Raises:
        CertError: ``path`` exists and ``force`` is False.
    """
    path = Path(path)
    if path.exists() and not force:
        raise CertError(f"{path}: exists already; --force writes new passwords")
    path.parent.mkdir(parents=True, exist_ok=True)
    names = [LAUNCHER, *map(str, sorted(set(drone_ids)))]
    _write(path, "".join(f"{n}:{secrets.token_urlsafe(16)}\n" for n in names).encode(),
           private=True)
    return path
