"""Certificates for a deployment: one CA, and one key + certificate per identity of the inventory.

`swarmpath certs --inventory FILE --out DIR` writes, flat in DIR, named after the certificate's common
name (CN), which is also the name the routers' access control knows it by:

    ca.crt, ca.key                  the deployment's CA (keep ca.key off the robots)
    router-<host>.crt/.key          a host's router: server and client auth (it listens and it connects),
                                    SAN = the host's name, address and listen addresses (+ localhost)
    robot-<id>.crt/.key             one agent process that is one robot: client auth
    agents-<host>-<k>.crt/.key      an agent process that hosts several robots (agents_per_process > 1)
    world.crt/.key, monitor.crt/.key
    robot-<id>.sign, agents-<host>-<k>.sign   an agent process's Ed25519 signing key (agent/signing/material.py)
    roster.json                     public: every agent process's signing key and the robots it hosts

Keys are ECDSA P-256 (rustls, which Zenoh uses, accepts them), written 0600. Re-running keeps the CA and
every certificate that still matches the inventory, issues the missing ones, and refuses (CertError) to
replace one that no longer matches (e.g. a host's address changed) unless force=True, which re-creates
everything, the CA included. The signing keys are kept while the roster names exactly the inventory's
agent processes; a roster that no longer matches is refused in the same way (a new CA: new keys too).
A host needs only its own processes' keys and certificates, ca.crt and roster.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from agent.signing.material import ROSTER_NAME, SIGN_SUFFIX, Roster, SigningKey, write_signing_material
from deploy.hosts.inventory import Inventory, InventoryError, identities, load_inventory, router_names
from deploy.hosts.security import CA_NAME, ca_path, cert_path, key_path

CA_DAYS = 3650
LEAF_DAYS = 825
_CLOCK_SKEW = dt.timedelta(minutes=5)  # not-before in the past: a robot's clock a little behind still accepts


class CertError(ValueError):
    """Certificate material that cannot be used or would be overwritten; the message says which file."""


@dataclass(frozen=True)
class CertSpec:
    """What one certificate must say."""

    cn: str  # subject common name; the access control's cert_common_names matches it
    server: bool = False  # serverAuth too (routers); every certificate has clientAuth
    dns_names: tuple[str, ...] = ()
    ip_addresses: tuple[str, ...] = ()


@dataclass
class CertReport:
    out_dir: Path
    issued: list[str] = field(default_factory=list)  # CNs written this time
    kept: list[str] = field(default_factory=list)  # CNs already there and still matching
    ca_created: bool = False
    signing_kept: bool = False  # the signing keys and roster were there and still match


# ---------------------------------------------------------------------------------------------------------
# Building blocks (no inventory): a CA, a leaf, reading them back.


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _name(cn: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "swarmpath"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def new_key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    """A leaf signs its TLS handshakes; a CA also signs certificates and CRLs."""
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def make_ca(
    cn: str = "swarmpath CA", days: int = CA_DAYS
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = new_key()
    now = _now()
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(_name(cn))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _CLOCK_SKEW)
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def make_leaf(
    spec: CertSpec,
    ca_key: ec.EllipticCurvePrivateKey,
    ca_cert: x509.Certificate,
    days: int = LEAF_DAYS,
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = new_key()
    now = _now()
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if spec.server else [])
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(spec.cn))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _CLOCK_SKEW)
        .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_cert.public_key()),  # type: ignore[arg-type]
            critical=False,
        )
    )
    sans = _sans(spec)
    if sans:
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    return key, builder.sign(ca_key, hashes.SHA256())


def _sans(spec: CertSpec) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = [x509.DNSName(d) for d in spec.dns_names]
    names += [x509.IPAddress(ipaddress.ip_address(a)) for a in spec.ip_addresses]
    return names


def cert_matches(cert: x509.Certificate, spec: CertSpec, ca_cert: x509.Certificate) -> str | None:
    """None when `cert` says what `spec` asks and was issued by `ca_cert`; otherwise what differs."""
    cns = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if cns != [spec.cn]:
        return f"common name {cns} instead of {spec.cn!r}"
    if cert.issuer != ca_cert.subject:
        return "issued by another CA"
    try:
        cert.verify_directly_issued_by(ca_cert)
    except (ValueError, TypeError, InvalidSignature):
        return "issued by another CA (same name, other key)"
    if cert.not_valid_after_utc <= _now():
        return "expired"
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        have = (
            set(san.get_values_for_type(x509.DNSName)),
            {str(a) for a in san.get_values_for_type(x509.IPAddress)},
        )
    except x509.ExtensionNotFound:
        have = set(), set()
    want = set(spec.dns_names), {str(ipaddress.ip_address(a)) for a in spec.ip_addresses}
    if have != want:
        return f"names {sorted(have[0] | have[1])} instead of {sorted(want[0] | want[1])}"
    try:
        eku = set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
    except x509.ExtensionNotFound:
        eku = set()
    if (ExtendedKeyUsageOID.SERVER_AUTH in eku) != spec.server or ExtendedKeyUsageOID.CLIENT_AUTH not in eku:
        return "wrong key usage (server/client auth)"
    return None


# ---------------------------------------------------------------------------------------------------------
# Files.


def key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _write_atomic(path: Path, data: bytes, mode: int) -> None:
    """Write via a temporary file in the same directory, chmod'ed before any byte lands, then rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_pair(cert_dir: Path, name: str, key: ec.EllipticCurvePrivateKey, cert: x509.Certificate) -> None:
    _write_atomic(key_path(cert_dir, name), key_pem(key), 0o600)
    _write_atomic(cert_path(cert_dir, name), cert_pem(cert), 0o644)


def read_pair(cert_dir: Path, name: str) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    kp, cp = key_path(cert_dir, name), cert_path(cert_dir, name)
    try:
        key = serialization.load_pem_private_key(kp.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as e:
        raise CertError(f"{kp}: cannot read the private key: {e}") from None
    try:
        cert = x509.load_pem_x509_certificate(cp.read_bytes())
    except (OSError, ValueError) as e:
        raise CertError(f"{cp}: cannot read the certificate: {e}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertError(f"{kp}: expected an EC private key")
    if key.public_key().public_numbers() != cert.public_key().public_numbers():  # type: ignore[union-attr]
        raise CertError(f"{kp}: does not belong to {cp}")
    return key, cert


def issue(
    specs: list[CertSpec],
    out_dir: Path,
    *,
    force: bool = False,
    ca_cn: str = "swarmpath CA",
    days: int = LEAF_DAYS,
) -> CertReport:
    """Make sure out_dir holds the CA and one matching certificate per spec (see the module docstring)."""
    out_dir = Path(out_dir)
    names = [s.cn for s in specs]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise CertError(f"duplicate certificate names: {sorted(dup)}")
    if CA_NAME in names:
        raise CertError(f"{CA_NAME!r} is reserved for the CA")
    if out_dir.exists() and not out_dir.is_dir():
        raise CertError(f"{out_dir}: not a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    report = CertReport(out_dir=out_dir)

    have_ca = ca_path(out_dir).exists() or key_path(out_dir, CA_NAME).exists()
    if have_ca and not force:
        ca_key, ca_cert = read_pair(out_dir, CA_NAME)
    else:
        if not force:
            stray = [n for n in names if cert_path(out_dir, n).exists() or key_path(out_dir, n).exists()]
            if stray:
                raise CertError(
                    f"{out_dir}: has certificates ({', '.join(stray[:5])}{'...' if len(stray) > 5 else ''}) "
                    "but no CA; use --force to re-create everything"
                )
        ca_key, ca_cert = make_ca(ca_cn)
        write_pair(out_dir, CA_NAME, ca_key, ca_cert)
        report.ca_created = True

    todo: list[CertSpec] = []
    for spec in specs:
        exists = cert_path(out_dir, spec.cn).exists() or key_path(out_dir, spec.cn).exists()
        if not exists or force or report.ca_created:
            todo.append(spec)
            continue
        _, cert = read_pair(out_dir, spec.cn)
        why = cert_matches(cert, spec, ca_cert)
        if why is not None:
            raise CertError(
                f"{cert_path(out_dir, spec.cn)}: exists but no longer matches the inventory ({why}); "
                "use --force to re-create everything"
            )
        report.kept.append(spec.cn)
    for spec in todo:
        key, cert = make_leaf(spec, ca_key, ca_cert, days=days)
        write_pair(out_dir, spec.cn, key, cert)
        report.issued.append(spec.cn)
    return report


# ---------------------------------------------------------------------------------------------------------
# From an inventory.


def inventory_specs(inv: Inventory) -> list[CertSpec]:
    """One CertSpec per identity of the inventory (deploy.hosts.inventory.identities)."""
    specs = []
    for ident in identities(inv):
        if ident.role == "router":
            dns, ips = router_names(inv, inv.host(ident.host))
            specs.append(CertSpec(ident.cn, server=True, dns_names=tuple(dns), ip_addresses=tuple(ips)))
        else:
            specs.append(CertSpec(ident.cn))
    return specs


def issue_for_inventory(
    inv: Inventory, out_dir: Path, *, force: bool = False, days: int = LEAF_DAYS
) -> CertReport:
    """The certificates of every identity, and the agent processes' signing material beside them."""
    report = issue(inventory_specs(inv), out_dir, force=force, ca_cn=f"swarmpath CA ({inv.swarm})", days=days)
    signers = [(i.cn, list(i.robots)) for i in identities(inv) if i.role == "agents"]
    report.signing_kept = not (force or report.ca_created) and _signing_matches(Path(out_dir), signers)
    if not report.signing_kept:
        write_signing_material(out_dir, signers, inv.swarm)
    return report


def _signing_matches(out_dir: Path, signers: list[tuple[str, list[int]]]) -> bool:
    """Does out_dir hold a roster of exactly these signers and each one's key? False if it holds none;
    CertError if it holds another one (the inventory changed: re-running must not swap keys silently)."""
    path = out_dir / ROSTER_NAME
    if not path.exists():
        return False
    try:
        roster = Roster.load(path)
        have = {cn: list(roster.ids_of(cn)) for cn in roster.signers}
        raw = serialization.Encoding.Raw, serialization.PublicFormat.Raw
        keys_ok = all(
            SigningKey.load(out_dir / f"{cn}{SIGN_SUFFIX}").public == roster.key_of(cn).public_bytes(*raw)
            for cn in have
        )
    except (OSError, ValueError) as e:
        raise CertError(f"{path}: cannot read the signing material: {e}") from None
    if have != {cn: sorted(ids) for cn, ids in signers} or not keys_ok:
        raise CertError(
            f"{path}: exists but no longer matches the inventory's agent processes; "
            "use --force to re-create everything"
        )
    return True


def certs_command(args: argparse.Namespace) -> int:
    """`swarmpath certs`: the argparse layer's body (deploy/cli.py); InventoryError/CertError -> exit 2."""
    try:
        if args.days < 1:
            raise CertError(f"--days: expected a number of days >= 1, got {args.days}")
        inv = load_inventory(args.inventory)
        out = args.out if args.out is not None else inv.security.cert_dir
        if out is None:
            raise CertError(
                '--out: needed (the inventory\'s security.mode is "tcp", so it names no cert_dir)'
            )
        report = issue_for_inventory(inv, out, force=args.force, days=args.days)
    except (InventoryError, CertError) as e:
        print(f"swarmpath: error: {e}", file=sys.stderr)
        return 2
    what = "created a new CA" if report.ca_created else "kept the CA"
    signing = "kept the signing keys" if report.signing_kept else "wrote new signing keys and roster.json"
    print(
        f"{report.out_dir}: {what}; issued {len(report.issued)} certificates, kept {len(report.kept)}; {signing}"
    )
    if inv.security.cert_dir is not None and Path(out).resolve() != inv.security.cert_dir:
        print(f"note: the inventory's security.cert_dir is {inv.security.cert_dir}; the configs point there")
    print(f"keep {key_path(report.out_dir, CA_NAME)} off the robots: it can issue any identity")
    return 0
