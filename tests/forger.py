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

import zenoh

from agent.agent_process import parse_ids
from agent.core.wire import WireError, decode, encode
from agent.keys import Keys, batch_range
from agent.messages import MessageError, decode_batch, encode_batch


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
                keys.state(v), lambda s, v=v: inbox.put_nowait((None, [(v, s.payload.to_bytes())]))
            )
            for v in victims
        ]
        subs.append(session.declare_subscriber(keys.batch_all, lambda s: _queue_batch(s, victims, inbox)))
        emit("ready")
        n = 0
        while not stop.is_set():
            try:
                batch_key, entries = inbox.get(timeout=0.05)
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
                lies[v] = encode(msg._replace(cost=0.0, hops=0, request=False))
            for v, lie in lies.items():
                session.put(keys.state(v), lie)
            if batch_key is not None and lies:
                session.put(batch_key, encode_batch(lies))
            before, n = n, n + len(lies)
            if lies and (before == 0 or before // 50 != n // 50):
                emit("forged", n=n)
        del subs
    return 0


def _queue_batch(sample: zenoh.Sample, victims: set[int], inbox: queue.Queue) -> None:
    key = str(sample.key_expr)
    try:
        entries, _ = decode_batch(sample.payload.to_bytes(), *batch_range(key))
    except (MessageError, ValueError):
        return
    mine = [(v, p) for v, p in entries if v in victims]
    if mine:
        inbox.put_nowait((key, mine))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cfg", required=True)
    ap.add_argument("--swarm", required=True)
    ap.add_argument("--victims", type=parse_ids, required=True)
    a = ap.parse_args()
    sys.exit(main(zenoh.Config.from_file(a.cfg), a))
