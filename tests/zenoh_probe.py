"""A plain zenoh-python program for the multi-host tests (not a test): one small role per sub-command.

    python zenoh_probe.py --cfg FILE router                 # open, say ready, wait for SIGTERM
    python zenoh_probe.py --cfg FILE pub KEY [KEY ...]      # put "<seq>" on every KEY every --period s
    python zenoh_probe.py --cfg FILE sub KEYEXPR            # print every sample
    python zenoh_probe.py --cfg FILE token KEY              # declare a liveliness token and hold it
    python zenoh_probe.py --cfg FILE watch KEYEXPR          # print liveliness PUT/DELETE (with history)

Every event is one JSON line on stdout: {"event": "ready"|"sample"|"alive"|"gone"|"error", ...,
"t": time.time()}; the namespaces share the machine's clock, so times compare across processes. A
session that cannot open prints {"event": "error"} and exits 1. Callbacks only queue; the main thread
prints (Zenoh callbacks must not block).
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


def emit(event: str, **fields: object) -> None:
    print(json.dumps({"event": event, "t": time.time(), **fields}), flush=True)


def main(conf: zenoh.Config, args: argparse.Namespace) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        emit("error", error=str(e))
        return 1
    events: queue.Queue = queue.Queue()
    with session:
        keep = []  # declared entities live as long as the session
        if args.role == "sub":
            keep.append(
                session.declare_subscriber(
                    args.keys[0], lambda s: events.put(("sample", str(s.key_expr), s.payload.to_string()))
                )
            )
        elif args.role == "watch":

            def on_token(s: zenoh.Sample) -> None:
                events.put(("alive" if s.kind == zenoh.SampleKind.PUT else "gone", str(s.key_expr), ""))

            keep.append(session.liveliness().declare_subscriber(args.keys[0], on_token, history=True))
        elif args.role == "token":
            keep += [session.liveliness().declare_token(k) for k in args.keys]
        emit("ready", zid=str(session.info.zid()))
        seq = 0
        while not stop.is_set():
            if args.role == "pub":
                for k in args.keys:
                    session.put(k, f"{seq}")
                seq += 1
            deadline = time.monotonic() + args.period
            while (left := deadline - time.monotonic()) > 0 and not stop.is_set():
                try:
                    kind, key, payload = events.get(timeout=min(left, 0.05))
                except queue.Empty:
                    continue
                emit(kind, key=key, payload=payload)
        del keep
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cfg", required=True, help="Zenoh config file (JSON5)")
    ap.add_argument("--period", type=float, default=0.05, help="[s] between puts (pub), and poll step")
    ap.add_argument("role", choices=["router", "pub", "sub", "token", "watch"])
    ap.add_argument("keys", nargs="*")
    args = ap.parse_args()
    sys.exit(main(zenoh.Config.from_file(args.cfg), args))
