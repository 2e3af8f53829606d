"""`swarmpath certs`: a CA and one certificate per identity, each agent process's signing key and the
roster; keys 0600; no silent overwrite."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from agent.signing.material import ROSTER_NAME, Roster, SigningKey
from deploy.cli import main as cli_main
from deploy.hosts.certs import (
    CertError,
    CertSpec,
    cert_matches,
    inventory_specs,
    issue,
    issue_for_inventory,
    read_pair,
)
from deploy.hosts.inventory import identities, load_inventory

EXAMPLE = Path(__file__).resolve().parents[1] / "deploy" / "inventory.example.toml"


def load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def cn(cert: x509.Certificate) -> str:
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value  # type: ignore[return-value]


def eku(cert: x509.Certificate) -> set:
    return set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)


def sans(cert: x509.Certificate) -> set[str]:
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return set(san.get_values_for_type(x509.DNSName)) | {
        str(a) for a in san.get_values_for_type(x509.IPAddress)
    }


@pytest.fixture(scope="module")
def issued(tmp_path_factory):
    out = tmp_path_factory.mktemp("certs")
    return out, issue_for_inventory(load_inventory(EXAMPLE), out)


def test_one_certificate_per_identity(issued):
    out, report = issued
    assert report.ca_created and not report.kept
    names = sorted(p.stem for p in out.glob("*.crt"))
    assert names == sorted(
        ["ca", "router-a", "router-b", "router-c", "agents-b-0", "agents-b-1", "agents-c-0", "agents-c-1",
         "robot-100", "world", "monitor"]
    )  # fmt: skip
    ca = load(out / "ca.crt")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for crt in out.glob("*.crt"):
        cert = load(crt)
        assert cn(cert) == (crt.stem if crt.stem != "ca" else "swarmpath CA (lab)")
        if crt.stem != "ca":
            cert.verify_directly_issued_by(ca)
            assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca


def test_router_is_server_and_client_with_its_names(issued):
    out, _ = issued
    router = load(out / "router-b.crt")
    assert eku(router) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
    assert sans(router) == {"b", "localhost", "127.0.0.1", "10.213.0.2"}
    robot = load(out / "robot-100.crt")
    assert eku(robot) == {ExtendedKeyUsageOID.CLIENT_AUTH}


def test_keys_are_private(issued):
    out, _ = issued
    for key in out.glob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
        read_pair(out, key.stem)  # and belong to their certificate
    assert not list(out.glob(".*"))  # no temporary files left


def test_rerun_keeps_everything(tmp_path):
    inv = load_inventory(EXAMPLE)
    first = issue_for_inventory(inv, tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    again = issue_for_inventory(inv, tmp_path)
    assert not again.ca_created and again.issued == [] and sorted(again.kept) == sorted(first.issued)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_rerun_issues_only_what_is_new(tmp_path):
    specs = [CertSpec("robot-1"), CertSpec("robot-2")]
    issue(specs[:1], tmp_path)
    old = (tmp_path / "robot-1.crt").read_bytes()
    report = issue(specs, tmp_path)
    assert report.issued == ["robot-2"] and report.kept == ["robot-1"]
    assert (tmp_path / "robot-1.crt").read_bytes() == old


def test_a_certificate_that_no_longer_matches_is_not_overwritten_without_force(tmp_path):
    issue([CertSpec("router-a", server=True, ip_addresses=("10.0.0.1",))], tmp_path)
    old = (tmp_path / "router-a.crt").read_bytes()
    moved = [CertSpec("router-a", server=True, ip_addresses=("10.0.0.9",))]
    with pytest.raises(CertError, match=r"router-a.crt: exists but no longer matches .*10.0.0.9.*--force"):
        issue(moved, tmp_path)
    assert (tmp_path / "router-a.crt").read_bytes() == old
    report = issue(moved, tmp_path, force=True)
    assert report.ca_created and report.issued == ["router-a"]
    _, cert = read_pair(tmp_path, "router-a")
    _, ca = read_pair(tmp_path, "ca")
    assert cert_matches(cert, moved[0], ca) is None


def test_certificates_without_their_ca_are_an_error(tmp_path):
    issue([CertSpec("robot-1")], tmp_path)
    (tmp_path / "ca.crt").unlink()
    (tmp_path / "ca.key").unlink()
    with pytest.raises(CertError, match="no CA; use --force"):
        issue([CertSpec("robot-1")], tmp_path)


def test_a_certificate_of_another_ca_is_reported(tmp_path):
    issue([CertSpec("robot-1")], tmp_path / "x")
    issue([CertSpec("robot-2")], tmp_path / "y")
    for suffix in ("crt", "key"):
        (tmp_path / "y" / f"robot-1.{suffix}").write_bytes(
            (tmp_path / "x" / f"robot-1.{suffix}").read_bytes()
        )
    with pytest.raises(CertError, match="another CA"):
        issue([CertSpec("robot-1")], tmp_path / "y")


def test_specs_follow_the_inventory():
    specs = {s.cn: s for s in inventory_specs(load_inventory(EXAMPLE))}
    assert specs["router-a"].server and "10.213.0.1" in specs["router-a"].ip_addresses
    assert not specs["robot-100"].server and specs["robot-100"].dns_names == ()


def test_cli(tmp_path, capsys):
    out = tmp_path / "certs"
    assert cli_main(["certs", "--inventory", str(EXAMPLE), "--out", str(out)]) == 0
    assert "issued 10 certificates" in capsys.readouterr().out
    assert cli_main(["certs", "--inventory", str(EXAMPLE), "--out", str(out)]) == 0
    assert "issued 0 certificates, kept 10" in capsys.readouterr().out
    (out / "world.key").write_text("garbage")
    assert cli_main(["certs", "--inventory", str(EXAMPLE), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "world.key: cannot read the private key" in err and "Traceback" not in err
    assert cli_main(["certs", "--inventory", str(EXAMPLE), "--out", str(out), "--force"]) == 0
    assert "created a new CA" in capsys.readouterr().out


def test_signing_material_for_every_agent_process(issued):
    out, report = issued
    roster = Roster.load(out / ROSTER_NAME)
    agents = [i for i in identities(load_inventory(EXAMPLE)) if i.role == "agents"]
    assert list(roster.signers) == [i.cn for i in agents] and not report.signing_kept
    raw = serialization.Encoding.Raw, serialization.PublicFormat.Raw
    for ident in agents:
        assert roster.ids_of(ident.cn) == ident.robots
        key = out / f"{ident.cn}.sign"
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
        assert SigningKey.load(key).public == roster.key_of(ident.cn).public_bytes(*raw)


def test_a_roster_that_no_longer_matches_is_not_overwritten_without_force(tmp_path):
    inv = load_inventory(EXAMPLE)
    issue_for_inventory(inv, tmp_path)
    assert issue_for_inventory(inv, tmp_path).signing_kept
    roster = json.loads((tmp_path / ROSTER_NAME).read_text())
    roster["signers"][0]["ids"] = [0]  # as if the inventory had moved robots between processes
    (tmp_path / ROSTER_NAME).write_text(json.dumps(roster))
    with pytest.raises(CertError, match=r"roster.json: exists but no longer matches .*--force"):
        issue_for_inventory(inv, tmp_path)
    before = (tmp_path / "robot-100.sign").read_text()
    assert not issue_for_inventory(inv, tmp_path, force=True).signing_kept
    assert (tmp_path / "robot-100.sign").read_text() != before
