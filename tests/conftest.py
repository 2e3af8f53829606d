"""Fixtures shared by the test modules that start real processes."""

from __future__ import annotations

import pytest
from processes import Procs


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    yield ps
    ps.close()
