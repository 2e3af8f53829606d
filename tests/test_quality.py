"""`python -m deploy.bench quality`: path lengths against OMPL (deploy/experiments/quality.py)."""

from __future__ import annotations

import pytest

from deploy.experiments import quality
from deploy.experiments.bench import main


def test_without_ompl_it_says_how_to_install_it_and_exits_2(monkeypatch, capsys) -> None:
    monkeypatch.setattr(quality, "ompl_available", lambda: False)
    assert main(["quality", "--worlds", "fig8_doors"]) == 2
    assert "pip install 'swarmpath[quality]'" in capsys.readouterr().err


def test_a_world_that_is_not_shipped_is_refused(monkeypatch, capsys) -> None:
    monkeypatch.setattr(quality, "ompl_available", lambda: True)
    assert main(["quality", "--worlds", "fig8_doors,nowhere"]) == 2
    assert "not a shipped world: nowhere" in capsys.readouterr().err


def test_the_table_marks_collisions_and_misses() -> None:
    m = quality.Measured
    row = quality.Row("w", m(2.0, 0.0), None, m(1.2, 0.01), 1.0, m(1.05, 0.02), m(1.0, 0.03))
    text = quality.table([row], "bitstar")
    line = next(ln for ln in text.splitlines() if ln.startswith("w "))
    assert line.split()[1:8] == ["2.000!", "-", "1.200", "1.000", "1.050", "1.000", "1.200"]
    assert line.split()[8] == ">"  # 1.2 is above the 1.10x target
    assert row.ratio == pytest.approx(1.2)


@pytest.mark.zenoh  # OMPL solves in a forked child process
@pytest.mark.slow
def test_fig8_every_path_is_measured_and_the_smoothed_one_is_as_short_as_ompls() -> None:
    if not quality.ompl_available():
        pytest.skip("ompl is not installed (the optional extra quality)")
    lines: list[str] = []
    row = quality.quality_row("fig8_doors", 1.0, "bitstar", lines.append)
    assert len(lines) == 3
    assert row.paper is not None and row.swept is not None and row.smoothed is not None
    assert row.ompl is not None and row.ompl_raw is not None and row.bound is not None
    assert row.smoothed.length <= row.swept.length
    assert row.smoothed.clearance is not None and row.smoothed.clearance > 0.0
    # nothing that fits the box is shorter than the disk's bound
    for m in (row.swept, row.smoothed, row.ompl):
        assert m.length >= row.bound - 1e-6
    assert row.ratio is not None and row.ratio <= quality.TARGET
