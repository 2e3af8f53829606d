"""What the world service puts, and the versions agents check their readings against.

Every put of the world is made with CongestionControl.BLOCK. Zenoh's default, DROP, drops a put
silently when the session's queue toward the router stays full for a moment, and under load it lost
pushes to every process at once: a robot whose last change was among them kept a stale reading for
good (measured in docs/transport.md, "A robot that missed a push"). A push is made once, on change,
so nothing else would repair it; the state messages agents put every round stay DROP.

Besides, an agent asks world/sense_versions/<lo>-<hi> now and then (agent/zenoh/world_sensors.py)
and asks for the readings it holds older than the world's: a push lost any other way (a link closed
and opened again) is repaired within that period.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping

import zenoh

from agent.protocol.keys import Keys
from agent.protocol.messages import encode_readings, encode_sense_versions
from agent.zenoh.hub import Hub

RELIABLE = zenoh.CongestionControl.BLOCK


def put(hub: Hub, key: str, payload: bytes) -> None:
    hub.session.put(key, payload, congestion_control=RELIABLE)


def push_changed(
    hub: Hub, keys: Keys, spans: set[tuple[int, int]], epoch: int, version: int, changed: dict[int, bytes]
) -> None:
    """Each robot's changed reading on its key, and one sample per asked run lo..hi with changes."""
    for rid, payload in changed.items():
        put(hub, keys.sense(rid), payload)
    ids = sorted(changed)
    for lo, hi in spans:
        flat: list[int | bytes] = []
        for rid in ids[bisect.bisect_left(ids, lo) : bisect.bisect_right(ids, hi)]:
            flat += (rid, changed[rid])
        if flat:
            put(hub, keys.sense_bulk(lo, hi), encode_readings(epoch, version, lo, hi, flat))


def versions_of(epoch: int, ids: list[int], sense_version: Mapping[int, int], lo: int, hi: int) -> bytes:
    """The world/sense_versions/<lo>-<hi> answer: the version of each reading of lo..hi (`ids`: the
    world's robots, ascending)."""
    flat: list[int] = []
    for rid in ids[bisect.bisect_left(ids, lo) : bisect.bisect_right(ids, hi)]:
        flat += (rid, sense_version[rid])
    return encode_sense_versions(epoch, lo, hi, flat)
