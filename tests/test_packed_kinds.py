"""PackedAgents._kinds (agent/run/packed/paper.py): where a signed batch's claim finds its next hop's
proof, one table per route and source, held to the four lookups it replaced (hosted here, the
source's signer, a robot alone, a third process's held row) on random rosters, hosts and next hops,
ids past the tables and none (-1) among them, and a source the roster does not know."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from agent.run.packed.paper import _ALONE, _OTHER, _OWN, _SAME, PackedAgents, _lookup, _mask


def _signer_of(signer_ix: np.ndarray, ids: np.ndarray) -> np.ndarray:  # BatchReader.signer_of
    inside = (ids >= 0) & (ids < len(signer_ix))
    out = np.full(len(ids), -1, np.int64)
    out[inside] = signer_ix[ids[inside]]
    return out


@pytest.mark.parametrize("seed", range(40))
def test_the_kinds_table_places_every_next_hop_as_the_four_lookups_did(seed: int) -> None:
    rng = np.random.default_rng(seed)
    top = int(rng.integers(1, 60))
    signer_ix = rng.integers(-1, 4, top + 2)  # -1: a robot nobody signs for
    alone = np.zeros(top + 2, bool)
    for k in range(4):  # a signer of one robot speaks alone
        ids = np.flatnonzero(signer_ix == k)
        alone[ids] = len(ids) == 1
    hosts = _mask(rng.choice(top + 10, int(rng.integers(0, 12)), replace=False).tolist())
    heard = rng.random(top + 5) < 0.5
    source = int(rng.integers(-1, 4))
    me = SimpleNamespace(
        _route_version=1, _kinds_of=((-1, -1), np.zeros(0, np.int8)), _hosts=hosts,
        signer=SimpleNamespace(reader=SimpleNamespace(signer_ix=signer_ix, alone=alone)),
    )  # fmt: skip
    kinds = PackedAgents._kinds(me, source)  # type: ignore[arg-type]
    nxt = rng.integers(-1, top + 20, 200)
    kind = kinds[np.where((nxt >= 0) & (nxt < len(kinds) - 1), nxt, len(kinds) - 1)]
    own = _lookup(hosts, nxt)
    same = ~own & (_signer_of(signer_ix, nxt) == source)
    lone = ~own & ~same & _lookup(alone, nxt)
    assert np.array_equal(kind == _OWN, own)
    assert np.array_equal(kind == _SAME, same)
    assert np.array_equal(kind == _ALONE, lone)
    assert np.array_equal((kind == _OTHER) & _lookup(heard, nxt), ~own & ~same & ~lone & _lookup(heard, nxt))
