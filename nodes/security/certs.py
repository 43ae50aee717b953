"""`vhfi deploy certs`: a private certificate authority and one key and certificate per host.

Every inter-host Zenoh link is TLS with mutual authentication. Each host proves who it is with a
certificate whose common name is its host label (`pi`, `robot`, `laptop`); the routers' access control
matches on that name. The CA's private key signs the host certificates and is then needed only to add
a host: keep it off the robot network. Nothing here is committed: keys are made at deploy time.
"""

from __future__ import annotations

import dataclasses
import datetime
import ipaddress
import os
import pathlib

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from vhfi.schema.errors import VhfiError

CA_CERT = "ca.pem"
CA_KEY = "ca.key"  # needed only to sign new hosts; keep it apart from the hosts
DEFAULT_VALID_DAYS = 365


class CertError(VhfiError):
    """Certificates are missing, unreadable, or do not belong together; the message names the file."""


@dataclasses.dataclass(frozen=True)
class HostFiles:
    """Where one host's TLS material lives inside a certs folder."""

    ca_cert: pathlib.Path
    cert: pathlib.Path
    key: pathlib.Path

    @classmethod
    def in_dir(cls, certs_dir: pathlib.Path | str, host: str) -> "HostFiles":
        d = pathlib.Path(certs_dir) / host  # one self-contained folder per host: copy it to that machine
        return cls(ca_cert=d / CA_CERT, cert=d / f"{host}.pem", key=d / f"{host}.key")

    def check_present(self) -> None:
        missing = [str(p) for p in (self.ca_cert, self.cert, self.key) if not p.is_file()]
        if missing:
            raise CertError(f"missing TLS files {missing}; make them with `vhfi deploy certs FLEETFILE --out DIR` "
                            "and copy the host's folder DIR/<host> to that host")  # fmt: skip


def _new_key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "vhfi"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])  # fmt: skip


def _write_key(path: pathlib.Path, key) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # private keys: owner only
    os.fchmod(fd, 0o600)  # also when the file was there before, with another mode
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(path: pathlib.Path, cert: x509.Certificate) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_ca(out_dir: pathlib.Path, name: str = "vhfi fleet CA", valid_days: int = DEFAULT_VALID_DAYS):
    """A self-signed CA; writes ca.pem and ca.key (0600) and returns (cert, key)."""
    key = _new_key()
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name(name)).issuer_name(_name(name))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=valid_days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))  # fmt: skip
    _write_cert(out_dir / CA_CERT, cert)
    _write_key(out_dir / CA_KEY, key)
    return cert, key


def make_host_cert(out_dir: pathlib.Path, host: str, addresses: list[str], ca_cert: x509.Certificate, ca_key,
                   valid_days: int = DEFAULT_VALID_DAYS) -> HostFiles:  # fmt: skip
    """One host's key and certificate: common name = host label; names and IPs it is reached at as SANs.

    The same certificate serves both ends of a link (server and client auth), because a host's router
    both listens for and connects to the others.
    """
    key = _new_key()
    now = datetime.datetime.now(datetime.timezone.utc)
    sans: list[x509.GeneralName] = [x509.DNSName(host)]
    for addr in dict.fromkeys(addresses):
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(addr)))
        except ValueError:
            sans.append(x509.DNSName(addr))
    cert = (x509.CertificateBuilder().subject_name(_name(host)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=valid_days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))  # fmt: skip
    files = HostFiles.in_dir(out_dir, host)
    _write_cert(files.cert, cert)
    _write_key(files.key, key)
    _write_cert(files.ca_cert, ca_cert)
    return files


def load_ca(out_dir: pathlib.Path):
    """The CA written by make_ca, to sign more hosts."""
    try:
        cert = x509.load_pem_x509_certificate((out_dir / CA_CERT).read_bytes())
        key = serialization.load_pem_private_key((out_dir / CA_KEY).read_bytes(), password=None)
    except FileNotFoundError as exc:
        raise CertError(f"no CA in {out_dir}: {exc.filename} is missing") from None
    except ValueError as exc:
        raise CertError(f"the CA in {out_dir} cannot be read: {exc}") from None
    return cert, key


@dataclasses.dataclass(frozen=True)
class CertReport:
    """What `vhfi doctor` says about one host's certificate."""

    common_name: str
    sans: tuple[str, ...]
    not_after: datetime.datetime
    signed_by_ca: bool
    key_matches: bool


def inspect_host(files: HostFiles) -> CertReport:
    """Read a host's certificate and check it against its CA and its private key."""
    files.check_present()
    try:
        ca = x509.load_pem_x509_certificate(files.ca_cert.read_bytes())
        cert = x509.load_pem_x509_certificate(files.cert.read_bytes())
        key = serialization.load_pem_private_key(files.key.read_bytes(), password=None)
    except ValueError as exc:
        raise CertError(f"cannot read the TLS files of {files.cert.parent}: {exc}") from None
    try:
        cert.verify_directly_issued_by(ca)
        signed = True
    except (InvalidSignature, ValueError, TypeError):
        signed = False
    pub = serialization.PublicFormat.SubjectPublicKeyInfo
    enc = serialization.Encoding.DER
    key_matches = cert.public_key().public_bytes(enc, pub) == key.public_key().public_bytes(enc, pub)
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    try:
        san_ext = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        sans = tuple(str(v) for v in san_ext.get_values_for_type(x509.DNSName)) + tuple(
            str(v) for v in san_ext.get_values_for_type(x509.IPAddress))
    except x509.ExtensionNotFound:
        sans = ()
    return CertReport(common_name=cn[0].value if cn else "", sans=sans, not_after=cert.not_valid_after_utc,
                      signed_by_ca=signed, key_matches=key_matches)  # fmt: skip
