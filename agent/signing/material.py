"""Signing material: Ed25519 keys, the roster (each signer's key and the robot ids it hosts) and the
files they are kept in.

A signer is an agent process identity (`robot-<id>` for a process hosting one robot, `agents-...` for a
packed one) holding one Ed25519 key. The public roster maps each signer to its key and to the robot ids
it hosts, so every robot id has exactly one signer. The formats they sign: agent/signing/envelope.py.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import (
    Encoding,
    NoEncryption,
    PrivateFormat,
    PublicFormat,
)

from agent.core.limits import MAX_ROBOTS

ROSTER_VERSION = 1
ROSTER_NAME = "roster.json"
SIGN_SUFFIX = ".sign"


# --- keys and roster ---------------------------------------------------------------------------------


def verify(pubkey: Ed25519PublicKey | bytes, sig: bytes, data: bytes) -> bool:
    """Does sig sign data under pubkey (an Ed25519 key, or its 32 raw bytes)?"""
    try:
        key = Ed25519PublicKey.from_public_bytes(pubkey) if isinstance(pubkey, bytes) else pubkey
        key.verify(sig, data)
    except (InvalidSignature, ValueError):
        return False
    return True


class SigningKey:
    """One signer's private key."""

    def __init__(self, key: Ed25519PrivateKey) -> None:
        self._key = key
        self.public = key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)  # 32 bytes

    @classmethod
    def generate(cls) -> SigningKey:
        return cls(Ed25519PrivateKey.generate())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SigningKey:
        """A `<cn>.sign` file: the raw 32-byte seed as hex."""
        text = Path(path).read_text(encoding="ascii").strip()
        try:
            seed = bytes.fromhex(text)
        except ValueError:
            raise ValueError(f"{path}: not a hex seed") from None
        if len(seed) != 32:
            raise ValueError(f"{path}: a seed is 32 bytes, not {len(seed)}")
        return cls(Ed25519PrivateKey.from_private_bytes(seed))

    def seed_hex(self) -> str:
        return self._key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption()).hex()

    def sign(self, data: bytes) -> bytes:
        return self._key.sign(data)


class Roster:
    """Who signs for which robot: signer cn -> public key and hosted ids (public, roster.json)."""

    def __init__(self, swarm: str, signers: Iterable[tuple[str, bytes, Iterable[int]]]) -> None:
        self.swarm = swarm
        self.context = swarm.encode() + b"\0"  # what every signed statement of this swarm carries
        self._keys: dict[str, Ed25519PublicKey] = {}
        self._raw: dict[str, bytes] = {}
        self._ids: dict[str, tuple[int, ...]] = {}
        self._signer: dict[int, str] = {}
        for cn, key, ids in signers:
            if cn in self._keys:
                raise ValueError(f"signer {cn!r} listed twice")
            self._keys[cn] = Ed25519PublicKey.from_public_bytes(key)
            self._raw[cn] = key
            self._ids[cn] = tuple(sorted(ids))
            for i in self._ids[cn]:
                if i in self._signer:
                    raise ValueError(f"robot {i} has two signers: {self._signer[i]!r}, {cn!r}")
                self._signer[i] = cn

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Roster:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if not isinstance(data, dict) or data.get("version") != ROSTER_VERSION:
            raise ValueError(f"{path}: not a version-{ROSTER_VERSION} roster")
        swarm = data.get("swarm")
        signers = data.get("signers")
        if not isinstance(swarm, str) or not isinstance(signers, list):
            raise ValueError(  # noqa: TRY004 - a bad file, like every other refusal here
                f"{path}: a roster needs a swarm name and a list of signers"
            )
        rows = []
        for s in signers:
            if not isinstance(s, dict):
                raise ValueError(f"{path}: bad signer entry {s!r}")  # noqa: TRY004 - as above
            cn, key, ids = s.get("cn"), s.get("key"), s.get("ids")
            if not isinstance(cn, str) or not isinstance(key, str) or len(key) != 64:
                raise ValueError(f"{path}: bad signer entry {s!r}")
            if not isinstance(ids, list) or not all(type(i) is int and 0 <= i < MAX_ROBOTS for i in ids):
                raise ValueError(f"{path}: bad ids of signer {cn!r}")
            rows.append((cn, bytes.fromhex(key), ids))
        return cls(swarm, rows)

    def to_json(self) -> str:
        signers = [{"cn": cn, "key": self._raw[cn].hex(), "ids": list(ids)} for cn, ids in self._ids.items()]
        return json.dumps({"version": ROSTER_VERSION, "swarm": self.swarm, "signers": signers}, indent=1)

    def signer_of(self, robot: int) -> str | None:
        """The cn that signs for robot, None for a robot nobody signs for (its word is refused)."""
        return self._signer.get(robot)

    def key_of(self, cn: str) -> Ed25519PublicKey:
        return self._keys[cn]

    def ids_of(self, cn: str) -> tuple[int, ...]:
        return self._ids[cn]

    @property
    def signers(self) -> tuple[str, ...]:
        return tuple(self._keys)


def write_signing_material(
    directory: str | os.PathLike[str], signers: list[tuple[str, list[int]]], swarm: str
) -> Path:
    """Fresh keys for every (cn, ids): `<cn>.sign` files (0600) and roster.json (0644: public, and
    nobody else's to change), whatever the umask; returns the roster's path."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for cn, ids in signers:
        key = SigningKey.generate()
        _write(out / f"{cn}{SIGN_SUFFIX}", key.seed_hex() + "\n", 0o600)
        rows.append((cn, key.public, ids))
    roster_path = out / ROSTER_NAME
    _write(roster_path, Roster(swarm, rows).to_json() + "\n", 0o644)
    return roster_path


def _write(path: Path, text: str, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    os.fchmod(fd, mode)  # the umask, or an existing file's mode through O_CREAT, would have its say
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


# --- statements --------------------------------------------------------------------------------------


# --- a robot that speaks alone ------------------------------------------------------------------------
