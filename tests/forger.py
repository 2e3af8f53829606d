"""A hostile client for the multi-host tests (not a test): it re-publishes other robots' states as lies.

    python forger.py --cfg FILE --swarm S --victims 1-15

For every state message of a victim robot it receives, it puts the same message with cost 0 and hops
0 on the victim's own state key, and (for a victim in a packed process) in a batch on that process's
batch key: were either delivered, every neighbour of the victim would route through it. Prints {"event": "ready"} once subscribed, {"event": "forged", "n": ...} now and then, and
{"event": "error"} + exit 1 when its session cannot open (no valid certificate). Callbacks only queue.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
import time

import numpy as np
import zenoh

from agent.core.batch_frame import BatchError
from agent.core.paper.batch_wire import decode_batch as decode_state_batch
from agent.core.paper.batch_wire import encode_batch as encode_state_batch
from agent.core.paper.columns import Messages
from agent.core.paper.wire import decode, encode
from agent.core.types import StateMessage
from agent.core.wire import WireError, is_state_batch
from agent.protocol.keys import Keys, batch_range
from agent.protocol.messages import MessageError, decode_batch, encode_batch
from agent.run.process import parse_ids


def emit(event: str, **fields: object) -> None:
    print(json.dumps({"event": event, "t": time.time(), **fields}), flush=True)


def main(conf: zenoh.Config, args: argparse.Namespace) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        emit("error", error=str(e))
        return 1
    keys = Keys(args.swarm)
    victims = set(args.victims)
    inbox: queue.Queue = queue.Queue(maxsize=10_000)
    with session:
        # victims alone in a process speak on state/<v>, packed ones inside batch/<lo>-<hi>
        subs = [
            session.declare_subscriber(
                keys.state(v), lambda s, v=v: inbox.put_nowait((None, [(v, s.payload.to_bytes())], False))
            )
            for v in victims
        ]
        subs.append(session.declare_subscriber(keys.batch_all, lambda s: _queue_batch(s, victims, inbox)))
        emit("ready")
        n = 0
        while not stop.is_set():
            try:
                batch_key, entries, columnar = inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            lies = {}
            for v, payload in entries:
                try:
                    msg = decode(payload)
                except WireError:
                    continue
                if msg.cost == 0.0:
                    continue  # our own lie coming back (a session's own puts are not filtered)
                lies[v] = msg._replace(cost=0.0, hops=0, request=False)
            for v, lie in lies.items():
                session.put(keys.state(v), encode(lie))
            if batch_key is not None and lies:
                session.put(batch_key, _lie_batch(lies, columnar))
            before, n = n, n + len(lies)
            if lies and (before == 0 or before // 50 != n // 50):
                emit("forged", n=n)
        del subs
    return 0


def _lie_batch(lies: dict[int, StateMessage], columnar: bool) -> bytes:
    """The lies as a batch of the form the victims' process speaks."""
    if not columnar:
        return encode_batch({v: encode(m) for v, m in lies.items()})
    ids = sorted(lies)
    cols, sent = Messages.of([lies[v] for v in ids])
    return encode_state_batch(lies[ids[0]].round, np.array(ids, np.int64), sent, cols)


def _queue_batch(sample: zenoh.Sample, victims: set[int], inbox: queue.Queue) -> None:
    key = str(sample.key_expr)
    payload = sample.payload.to_bytes()
    try:
        run = batch_range(key)
        if is_state_batch(payload):  # a packed process's columns: its victims' rows as messages
            batch = decode_state_batch(payload, *run)
            rows = [k for k, rid in enumerate(batch.ids.tolist()) if rid in victims and batch.sent[k]]
            entries = [(int(batch.ids[k]), encode(batch.msgs.message(k, batch.round))) for k in rows]
        else:
            entries, _ = decode_batch(payload, *run)
    except (MessageError, BatchError, ValueError):
        return
    mine = [(v, p) for v, p in entries if v in victims]
    if mine:
        inbox.put_nowait((key, mine, is_state_batch(payload)))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cfg", required=True)
    ap.add_argument("--swarm", required=True)
    ap.add_argument("--victims", type=parse_ids, required=True)
    a = ap.parse_args()
    sys.exit(main(zenoh.Config.from_file(a.cfg), a))
