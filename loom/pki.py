"""The project's certificate authority: one CA, and a certificate for every service and person.

A secured project keeps its security folder (``security.dir`` in the project
file) laid out as::

    ca.crt  ca.key           the project CA (the key never leaves this folder)
    certs/NAME.crt NAME.key  one identity: a service (solver, glass, evolution, modbus) or a person
    tokens.json              bearer tokens, hashed (loom.access.TokenStore)

Every certificate names its identity as its subject's common name and as a DNS
name, so a client checks that the host it reached *is* that service (gRPC's
target-name override), whatever address it runs at; ``localhost``, 127.0.0.1 and
::1 are in every certificate too, and more names and addresses can be added for
stock tools (``loom certs issue glass --dns glass.lab --ip 10.0.0.5``).  Each is
valid for both ends of a connection (server and client authentication), since a
service serves and calls.  Keys are EC P-256, written 0600 and never logged.

The ``cryptography`` package does the X.509 work (docs/decisions.md says why).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from ._exceptions import LoomError

#: Days a CA and an issued certificate are valid.
CA_DAYS = 3650
CERT_DAYS = 825
CA_CERT = "ca.crt"
CA_KEY = "ca.key"
CERTS = "certs"
#: What an identity may be called: it is a DNS label of its certificate.
NAME = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9_-]{0,62})$")


class PkiError(LoomError):
    """A certificate authority or certificate that cannot be made or read."""

    reason = "PKI_INVALID"


@dataclass(frozen=True)
class Issued:
    """One identity's files."""

    name: str
    cert: Path
    key: Path
    ca: Path


def check_name(name: str) -> str:
    if not NAME.match(name):
        raise PkiError(f"identity {name!r}: letters, digits, '-' and '_', at most 63, starting with a letter or "
                       "digit")
    return name


def write_private(path: Path, data: bytes, *, keep_owner: bool = False) -> None:
    """``data`` into ``path`` with mode 0600 from the first byte (never world-readable, not even briefly).

    The file is replaced whole (a reader sees the old content or the new, never a
    part).  ``keep_owner``: the new file keeps the owner and group of the one it
    replaces, when this process may give them (root, or the owner itself) — a file
    handed to a service's user stays readable by it when someone else rewrites it.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        before = os.stat(path) if keep_owner else None
    except FileNotFoundError:
        before = None
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        if before is not None and (before.st_uid, before.st_gid) != (os.geteuid(), os.getegid()):
            try:
                os.fchown(f.fileno(), before.st_uid, before.st_gid)
            except PermissionError:  # not ours to give: the file is the writer's from now on
                pass
        f.write(data)
    os.replace(tmp, path)


def _write_public(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def has_ca(directory: str | Path) -> bool:
    d = Path(directory)
    return (d / CA_CERT).exists() and (d / CA_KEY).exists()


def init_ca(directory: str | Path, *, project: str = "loom", force: bool = False) -> Path:
    """Create the project CA in ``directory``; its certificate's path.  An existing CA is kept unless ``force``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    d = Path(directory)
    if has_ca(d) and not force:
        raise PkiError(f"{d / CA_CERT} exists already: a new CA would invalidate every certificate it issued "
                       "(pass --force to replace it)")
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "Loom"),
                         x509.NameAttribute(NameOID.COMMON_NAME, f"Loom CA of project {project}"[:64])])
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=CA_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    write_private(d / CA_KEY, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                 serialization.NoEncryption()))
    _write_public(d / CA_CERT, cert.public_bytes(serialization.Encoding.PEM))
    (d / CERTS).mkdir(exist_ok=True)
    return d / CA_CERT


def paths(directory: str | Path, name: str) -> Issued:
    d = Path(directory)
    return Issued(name, d / CERTS / f"{name}.crt", d / CERTS / f"{name}.key", d / CA_CERT)


def issue(directory: str | Path, name: str, *, dns: Iterable[str] = (), ips: Iterable[str] = (),
          days: int = CERT_DAYS) -> Issued:
    """A certificate and key for identity ``name``, signed by the CA in ``directory`` (replacing an older one)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    check_name(name)
    d = Path(directory)
    if not has_ca(d):
        raise PkiError(f"no project CA in {d}/: create it with `loom certs init`")
    try:
        ca_key = serialization.load_pem_private_key((d / CA_KEY).read_bytes(), password=None)
        ca_cert = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
    except (OSError, ValueError) as exc:
        raise PkiError(f"cannot read the project CA in {d}/: {exc}") from None
    addresses = []
    for ip in ("127.0.0.1", "::1", *ips):
        try:
            addresses.append(x509.IPAddress(ipaddress.ip_address(ip)))
        except ValueError:
            raise PkiError(f"--ip {ip!r} is not an IP address") from None
    names = [x509.DNSName(n) for n in dict.fromkeys([name, "localhost", *dns])]
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "Loom"),
                                     x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName([*names, *addresses]), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    out = paths(d, name)
    out.cert.parent.mkdir(exist_ok=True)
    # the key first: a certificate never stands beside a key that is not its own for longer than a rename
    write_private(out.key, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                              serialization.NoEncryption()))
    _write_public(out.cert, cert.public_bytes(serialization.Encoding.PEM))
    return out


@dataclass(frozen=True)
class CertInfo:
    name: str
    not_after: dt.datetime
    dns: tuple[str, ...]
    ips: tuple[str, ...]
    path: Path


def listing(directory: str | Path) -> list[CertInfo]:
    """The certificates issued in ``directory``, by name."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    out = []
    for path in sorted((Path(directory) / CERTS).glob("*.crt")):
        cert = x509.load_pem_x509_certificate(path.read_bytes())
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        try:
            san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            dns = tuple(san.get_values_for_type(x509.DNSName))
            ips = tuple(str(i) for i in san.get_values_for_type(x509.IPAddress))
        except x509.ExtensionNotFound:
            dns, ips = (), ()
        out.append(CertInfo(str(cn[0].value) if cn else path.stem, cert.not_valid_after_utc, dns, ips, path))
    return out
