"""A hostile client for the multi-host tests (not a test): it re-publishes other robots' states as lies.

    python forger.py --cfg FILE --swarm S --victims 1-15

For every state message of a victim robot it receives, it puts the same message on the victim's own
state key with cost 0 and hops 0: were it delivered, every neighbour of the victim would route through
it. Prints {"event": "ready"} once subscribed, {"event": "forged", "n": ...} now and then, and
{"event": "error"} + exit 1 when its session cannot open (no valid certificate). Callbacks only queue.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import queue
import signal
import sys
import threading
import time

import zenoh

from agent.core.wire import WireError, decode, encode
from agent.host import parse_ids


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
    base = f"swarmpath/{args.swarm}/state"
    inbox: queue.Queue = queue.Queue(maxsize=10_000)
    with session:
        subs = [
            session.declare_subscriber(
                f"{base}/{v}", lambda s, v=v: inbox.put_nowait((v, s.payload.to_bytes()))
            )
            for v in args.victims
        ]
        emit("ready")
        n = 0
        while not stop.is_set():
            try:
                v, payload = inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                msg = decode(payload)
            except WireError:
                continue
            if msg.cost == 0.0:
                continue  # our own lie coming back (a session's own puts are not filtered)
            lie = dataclasses.replace(msg, cost=0.0, hops=0, request=False)
            session.put(f"{base}/{v}", encode(lie))
            n += 1
            if n % 50 == 1:
                emit("forged", n=n)
        del subs
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cfg", required=True)
    ap.add_argument("--swarm", required=True)
    ap.add_argument("--victims", type=parse_ids, required=True)
    a = ap.parse_args()
    sys.exit(main(zenoh.Config.from_file(a.cfg), a))
