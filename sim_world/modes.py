"""The modes of what a run leaves in its folder, set whatever the umask (docs/security.md): the folders
that hold its state, logs and secrets are its user's alone (0700), and so is every file in them (0600);
what is there to be shared (result.json and the pictures) is readable by all (0644).

Every writer of a run's folder goes through these: the supervisor's logs (deploy/launch/supervisor.py),
the world's journal (sim_world/service.py), run.json (deploy/launch/credentials.py), the recorded
timeline and the event snapshots, and write_atomically (sim_world/result.py).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

PRIVATE_DIR = 0o700
PRIVATE_FILE = 0o600
SHARED_FILE = 0o644


def private_dir(path: Path) -> Path:
    """`path` made if missing (with its parents), its user's alone."""
    path.mkdir(parents=True, exist_ok=True)
    os.chmod(path, PRIVATE_DIR)
    return path


def open_private(path: Path, *, append: bool = False) -> BinaryIO:
    """`path` opened to write bytes (truncated, or appended to), 0600: an existing file is set to it
    too, since O_CREAT keeps an old file's mode."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
    fd = os.open(path, flags, PRIVATE_FILE)
    os.fchmod(fd, PRIVATE_FILE)
    return os.fdopen(fd, "ab" if append else "wb")


def write_private(path: Path, text: str, *, append: bool = False) -> None:
    with open_private(path, append=append) as f:
        f.write(text.encode("utf-8"))
