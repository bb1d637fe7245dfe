"""``polybot certs``: a CA, per-host and per-role certificates; and the checks on them.

Every Zenoh link between hosts, and every process's link to its own host's
router, is mutual TLS with certificates of one CA. A certificate's common
name is its identity (``host-<name>``, ``supervisor``, ``physics``,
``recorder``, ``module-<id>``), which access control matches
(``deploy/hosts/access.py``). A host's certificate also names the addresses
its router listens on (the host's address, and 127.0.0.1 for its own
processes), which the connecting side verifies.
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from bus.errors import PolybotError

CA_NAME = "ca"
DAYS = 365
LOOPBACK_NAMES = ("127.0.0.1", "localhost")


class CertError(PolybotError):
    """A certificate is missing, not of this CA, or not for the host that uses it."""


def host_identity(host: str) -> str:
    return f"host-{host}"


def module_identity(module_id: int) -> str:
    return f"module-{module_id}"


ROLE_IDENTITIES = ("supervisor", "physics", "recorder")


@dataclass(frozen=True)
class Identity:
    """One certificate to make: its common name and the names a server side answers to."""

    name: str
    addresses: tuple[str, ...] = ()


def _crypto():  # imported on use: only secured runs and `polybot certs` need it
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise CertError("certificates need the `cryptography` package; "
                        "run `pip install -e .` (it is a dependency of polybot)") from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _write(out: Path, name: str, key, cert) -> None:
    _, _, serialization, _, _, _ = _crypto()
    key_path = out / f"{name}.key"
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    key_path.chmod(0o600)
    (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _san(addresses: Iterable[str]):
    x509 = _crypto()[0]
    names = []
    for a in addresses:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(a)))
        except ValueError:
            names.append(x509.DNSName(a))
    return x509.SubjectAlternativeName(names)


def make_ca(out: Path, days: int = DAYS) -> None:
    """A new CA in ``out`` (``ca.pem``, ``ca.key``), replacing any there."""
    x509, hashes, _, ec, _, NameOID = _crypto()
    out.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "polybot CA")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    _write(out, CA_NAME, key, cert)


def make_identity(out: Path, identity: Identity, days: int = DAYS) -> None:
    """``<name>.pem`` and ``.key`` in ``out``, signed by the CA there."""
    x509, hashes, serialization, ec, EKU, NameOID = _crypto()
    try:
        ca_key = serialization.load_pem_private_key((out / f"{CA_NAME}.key").read_bytes(), None)
        ca = x509.load_pem_x509_certificate((out / f"{CA_NAME}.pem").read_bytes())
    except (OSError, ValueError) as err:
        raise CertError(f"{out}: no usable CA ({err}); run `polybot certs` without --add") from None
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    builder = (x509.CertificateBuilder()
               .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity.name)]))
               .issuer_name(ca.subject).public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(minutes=5))
               .not_valid_after(now + datetime.timedelta(days=days))
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.ExtendedKeyUsage([EKU.SERVER_AUTH, EKU.CLIENT_AUTH]),
                              critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                   ca_key.public_key()), critical=False)
               .add_extension(_san(identity.addresses or (identity.name,)), critical=False))
    _write(out, identity.name, key, builder.sign(ca_key, hashes.SHA256()))


@dataclass(frozen=True)
class CertInfo:
    path: Path
    common_name: str
    addresses: tuple[str, ...]
    fingerprint: str


def read_cert(path: Path) -> CertInfo:
    x509, _, serialization, _, _, NameOID = _crypto()
    try:
        data = path.read_bytes()
        cert = x509.load_pem_x509_certificate(data)
    except OSError:
        raise CertError(f"{path}: no such certificate; make it with `polybot certs`") from None
    except ValueError:
        raise CertError(f"{path}: not a PEM certificate; make it with `polybot certs`") from None
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        addresses = tuple(str(v) for v in san.get_values_for_type(x509.IPAddress)) + \
            tuple(san.get_values_for_type(x509.DNSName))
    except x509.ExtensionNotFound:
        addresses = ()
    der = cert.public_bytes(serialization.Encoding.DER)
    return CertInfo(path, str(names[0].value) if names else "", addresses,
                    hashlib.sha256(der).hexdigest())


def check_signed(certs: Path, name: str) -> CertInfo:
    """The certificate ``<name>.pem`` in ``certs``: present, with its key, signed by the CA."""
    x509 = _crypto()[0]
    info = read_cert(certs / f"{name}.pem")
    if not (certs / f"{name}.key").exists():
        raise CertError(f"{certs / name}.key: missing (the key of {info.path.name}); "
                        "make both with `polybot certs`")
    ca = x509.load_pem_x509_certificate((certs / f"{CA_NAME}.pem").read_bytes()) \
        if (certs / f"{CA_NAME}.pem").exists() else None
    if ca is None:
        raise CertError(f"{certs}/{CA_NAME}.pem: missing; make the CA with `polybot certs`")
    cert = x509.load_pem_x509_certificate(info.path.read_bytes())
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, Exception) as err:  # InvalidSignature has no message
        raise CertError(f"{info.path}: not signed by {certs}/{CA_NAME}.pem "
                        f"({type(err).__name__}); remake it with `polybot certs`") from None
    if info.common_name != name:
        raise CertError(f"{info.path}: its common name is {info.common_name!r}, not {name!r}; "
                        "remake it with `polybot certs`")
    return info


def check_host(certs: Path, host: str, address: str | None) -> CertInfo:
    """The host's certificate: of this CA, for this host, naming its address and loopback."""
    info = read_cert(certs / f"{host_identity(host)}.pem")
    if info.common_name != host_identity(host):
        raise CertError(f"{info.path} does not match host {host}: it is the certificate of "
                        f"{info.common_name!r}; remake it with `polybot certs --hosts HOSTS.toml`")
    info = check_signed(certs, host_identity(host))
    wanted = [a for a in (address, "127.0.0.1") if a]
    missing = [a for a in wanted if a not in info.addresses]
    if missing:
        raise CertError(f"{info.path} does not match host {host}: it is for "
                        f"{', '.join(info.addresses) or 'no address'}, not {missing[0]}; "
                        f"remake it with `polybot certs --hosts HOSTS.toml`")
    return info


def make_all(out: Path, hosts: dict[str, str | None], modules: Iterable[int],
             days: int = DAYS) -> list[Path]:
    """A CA, one certificate per host (its address and loopback) and per role; the paths."""
    make_ca(out, days)
    identities = [Identity(host_identity(h), tuple(a for a in (addr, *LOOPBACK_NAMES) if a))
                  for h, addr in hosts.items()]
    identities += [Identity(r) for r in ROLE_IDENTITIES]
    identities += [Identity(module_identity(m)) for m in modules]
    for identity in identities:
        make_identity(out, identity, days)
    return [out / f"{CA_NAME}.pem"] + [out / f"{i.name}.pem" for i in identities]
