"""The flags of signed mode, apart from the signers themselves: the agent process (agent/run/process.py)
reads them, and only signed mode loads agent.signing.signers (cryptography)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from agent.signing.signers import Signing


def add_signing_args(parser: argparse.ArgumentParser) -> None:
    """Signed mode (docs/security.md, "Signed routing state"): on iff both are given."""
    parser.add_argument("--roster", metavar="FILE", help="the swarm's public signing roster (roster.json)")
    parser.add_argument(
        "--sign-key", metavar="FILE", help="this process's private signing key (<cn>.sign, mode 0600)"
    )


def signing_from_args(args: argparse.Namespace, ids: list[int]) -> Signing | None:
    """The process's signing material, None for the unsigned wire; ValueError if only half given, or
    the key does not sign for these robots."""
    roster, key = getattr(args, "roster", None), getattr(args, "sign_key", None)
    if roster is None and key is None:
        return None
    if roster is None or key is None:
        raise ValueError("signed mode needs both --roster and --sign-key")
    from agent.signing.signers import Signing

    return Signing.load(roster, key, ids)
