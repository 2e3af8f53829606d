"""The round pace of an observer (deploy/observe/pace.py): a source's rounds may not run ahead of
ROUND_WINDOW plus MAX_ROUND_RATE rounds a second, whatever a forged report says; the attack of a
report at round 2^62 replayed against the monitor's view."""

from __future__ import annotations

import hypothesis.strategies as st
from hypothesis import given
from test_reports import NODE, STATS, view

from agent.core.limits import MAX_ROUND
from agent.protocol.report_batch import ReportBatcher, decode_report_batch
from agent.protocol.reports import encode_report
from deploy.observe.pace import ROUND_WINDOW, RoundPace


def test_a_source_keeps_its_pace_and_a_new_one_is_measured_from_the_highest_round() -> None:
    pace = RoundPace(window=10, rate=100.0)
    assert pace.admits("a", 10**9, 0.0)  # nothing to measure the first of all by
    pace.took("a", 50, 0.0)
    assert pace.admits("a", 60, 0.0) and not pace.admits("a", 61, 0.0)
    assert pace.admits("a", 160, 1.0) and not pace.admits("a", 161, 1.0)  # a second more: 100 rounds
    assert pace.admits("b", 60, 0.0) and not pace.admits("b", 61, 0.0)  # a newcomer joins at the top
    pace.forget("a")
    assert pace.admits("a", 60, 0.0) and not pace.admits("a", 61, 0.0)


def test_a_seeded_pace_measures_even_the_first_report() -> None:
    pace = RoundPace(window=10, rate=100.0)
    pace.seed(0, 5.0)
    assert pace.admits("a", 10, 5.0) and not pace.admits("a", 11, 5.0) and pace.admits("a", 110, 6.0)
    pace.took("a", 100, 6.0)
    pace.seed(0, 7.0)  # the swarm runs already: a later seed changes nothing
    assert not pace.admits("b", 111, 6.0)


@given(st.lists(st.tuples(st.integers(0, 5), st.floats(0.0, 2.0)), min_size=1, max_size=50))
def test_an_honest_source_that_runs_at_most_the_rate_is_always_admitted(steps) -> None:
    """Rounds that grow by at most rate x the time passed (plus the window) are never refused."""
    pace = RoundPace(window=10, rate=100.0)
    rnd, now = 0, 0.0
    pace.seed(0, 0.0)
    for gain, dt in steps:
        now += dt
        rnd += min(gain, int(100.0 * dt))
        assert pace.admits("a", rnd, now)
        pace.took("a", rnd, now)


def test_a_forged_report_far_ahead_is_refused_and_the_honest_ones_still_count() -> None:
    v = view()
    v.pace.seed(0, 0.0)
    honest = encode_report(NODE._replace(round=40), changed=30, sense_version=2, stats=STATS)
    v.on_report(7, honest, 1.0)
    for rnd in (2**62, MAX_ROUND + 1):  # malformed: past MAX_ROUND
        v.on_report(
            7, encode_report(NODE._replace(round=rnd), changed=rnd, sense_version=2, stats=STATS), 1.0
        )
    ahead = 40 + ROUND_WINDOW + 20_000  # within MAX_ROUND, far past the pace after 1 s
    v.on_report(
        7, encode_report(NODE._replace(round=ahead), changed=ahead, sense_version=2, stats=STATS), 1.0
    )
    assert v.refused == {"report": 2, "report_round": 1}
    v.on_report(7, encode_report(NODE._replace(round=42), changed=30, sense_version=2, stats=STATS), 1.1)
    assert v.reports[7].round == 42 and v.last_change() in (0, 30)  # 0 while 7 is not live


def test_a_report_batch_far_ahead_is_refused() -> None:
    import numpy as np

    v = view()
    v.pace.seed(0, 0.0)

    def batch(rnd: int) -> bytes:
        b = ReportBatcher(0, 1)
        payload = b.encode(
            rnd, np.arange(2), np.zeros(2, np.int8), np.ones(2), np.full(2, np.nan), np.ones(2),
            np.full(2, -1), np.ones(2, np.int64), np.zeros(2, np.int64), np.zeros(2, bool), np.arange(3),
            np.array([1, 0]), np.zeros(2, np.int64), STATS,
        )  # fmt: skip
        assert payload is not None
        return payload

    v.on_report_batch(0, 1, decode_report_batch(batch(5), 0, 1), 0.5)
    v.on_report_batch(0, 1, decode_report_batch(batch(5 + 10**6), 0, 1), 0.6)
    assert v.refused == {"report_round": 1} and v.reports[0].round == 5
