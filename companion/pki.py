"""The fleet's certificate authority and per-role credentials for mutual TLS on the bus.

Why per role and fleet: Zenoh's access control matches a link's peer by the common name (CN)
of the certificate it showed, and by nothing else of it (not the OU, not a SAN), so the CN
*is* the identity: ``<role>@<fleet>``. The role: ``vehicle-<id>``, ``mission`` (mission
control: the go), ``tracker`` (obstacle tracks), ``monitor`` (read only), ``replay``
(re-publishes recordings, only under a ``replay-`` fleet name: see :mod:`companion.security`)
and ``router`` (relays; trusted to forward what its own access control let in). The fleet:
the fleet whose keys the role may publish; a fleet's own authority issues for its own name,
an airspace's authority for any fleet of the airspace (``issue(..., fleet=...)``), so vehicle
3 of fleet north cannot speak as vehicle 3 of fleet south. One directory holds one authority:

    pki/ca.pem  ca.key            the authority (keep ca.key offline on a real fleet)
    pki/<role>.pem  <role>.key    one process's certificate and private key

Keys are ECDSA P-256 (rustls, which Zenoh's TLS link uses, accepts it), private keys are
written ``0600``. Certificates name ``localhost`` and ``127.0.0.1`` plus any ``hosts`` given,
so a TLS client that verifies the server's name (Zenoh's default) accepts them on loopback.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ["CA_CERT", "CA_KEY", "Credentials", "PkiError", "authority_of", "check_role",
           "common_name", "credentials", "fleet_of", "init_ca", "issue", "role_of"]

CA_CERT = "ca.pem"
CA_KEY = "ca.key"
_ROLE = re.compile(r"^(vehicle-(0|[1-9][0-9]{0,5})|mission|tracker|monitor|replay|router)$")
_DEFAULT_HOSTS = ("localhost", "127.0.0.1")
#: A fleet name is a key chunk (:data:`companion.scenario.KEY_CHUNK_PATTERN`).
_FLEET = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$")


class PkiError(ValueError):
    """A credential that cannot be made or used; the message says what to run."""


@dataclass(frozen=True)
class Credentials:
    """What one process presents on the bus: the fleet's CA and its own certificate and key."""

    ca_pem: Path
    certificate_pem: Path
    private_key_pem: Path

    @property
    def role(self) -> str:
        return role_of(self.certificate_pem)


def check_role(role: str) -> str:
    if not _ROLE.match(role):
        raise PkiError(f"unknown role {role!r}: expected vehicle-<id>, mission, tracker, "
                       "monitor, replay or router")
    return role


def common_name(role: str, fleet: str) -> str:
    """The CN of ``role``'s certificate for ``fleet``: what the access control matches."""
    return f"{role}@{fleet}"


def _cn(certificate_pem: Path) -> str:
    cert = x509.load_pem_x509_certificate(Path(certificate_pem).read_bytes())
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def role_of(certificate_pem: Path) -> str:
    """The role a certificate was issued for (its common name's part before ``@``)."""
    return _cn(certificate_pem).partition("@")[0]


def fleet_of(certificate_pem: Path) -> str:
    """The fleet a certificate was issued for (its common name's part after ``@``; "" for a
    certificate made before certificates carried the fleet: re-issue it)."""
    return _cn(certificate_pem).partition("@")[2]


def authority_of(ca_pem: Path) -> str:
    """The name an authority was made with (``pki init --fleet``): its router's fleet."""
    cert = x509.load_pem_x509_certificate(Path(ca_pem).read_bytes())
    org = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATION_NAME)
    return str(org[0].value).removeprefix("formation-companion ") if org else ""


def _new_key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _name(common_name: str, fleet: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"formation-companion {fleet}"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def init_ca(directory: Path, fleet: str, days: float = 365.0, force: bool = False) -> Path:
    """Make a new authority in ``directory``; refuses to replace one unless ``force``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    if (directory / CA_KEY).exists() and not force:
        raise PkiError(f"{directory / CA_KEY} exists: an authority is already there "
                       "(use --force to replace it and re-issue every credential)")
    key = _new_key()
    now = dt.datetime.now(dt.UTC)
    name = _name(f"{fleet} fleet CA", fleet)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    _write_key(directory / CA_KEY, key)
    (directory / CA_CERT).write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return directory / CA_CERT


def _san(hosts: tuple[str, ...]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in dict.fromkeys((*_DEFAULT_HOSTS, *hosts)):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def issue(directory: Path, role: str, days: float = 365.0, hosts: tuple[str, ...] = (),
          not_before: dt.datetime | None = None, into: Path | None = None,
          fleet: str | None = None) -> Credentials:
    """Issue ``role``'s certificate and key for ``fleet`` (default: the authority's own name),
    signed by the authority in ``directory``, into ``into`` (default: ``directory``; the
    authority's ``ca.pem`` is copied along, never its key).

    ``not_before`` (default: now) with ``days`` sets the validity window; tests back-date it
    to make an expired certificate."""
    directory = Path(directory)
    into = directory if into is None else Path(into)
    check_role(role)
    try:
        ca_cert = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
        ca_key = serialization.load_pem_private_key((directory / CA_KEY).read_bytes(), None)
    except FileNotFoundError as exc:
        raise PkiError(f"no authority in {directory}: run `companion pki init --dir {directory}` "
                       "first") from exc
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise PkiError(f"{directory / CA_KEY}: not an ECDSA key made by `companion pki init`")
    start = not_before or dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    org = ca_cert.subject.get_attributes_for_oid(NameOID.ORGANIZATION_NAME)[0].value
    authority = str(org).removeprefix("formation-companion ")
    fleet = authority if fleet is None else fleet
    if not _FLEET.match(fleet):
        raise PkiError(f"fleet {fleet!r} is not a fleet name (letters, digits, _ . -; at most 64)")
    key = _new_key()
    cert = (x509.CertificateBuilder().subject_name(_name(common_name(role, fleet), authority))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(start + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False,
                                         crl_sign=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(_san(hosts), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    into.mkdir(parents=True, exist_ok=True)
    if into != directory:
        (into / CA_CERT).write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    _write_key(into / f"{role}.key", key)
    (into / f"{role}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return credentials(into, role)


def credentials(directory: Path, role: str) -> Credentials:
    """``role``'s credentials in ``directory`` (paths; :func:`issue` makes them)."""
    directory = Path(directory)
    return Credentials(directory / CA_CERT, directory / f"{check_role(role)}.pem",
                       directory / f"{role}.key")
