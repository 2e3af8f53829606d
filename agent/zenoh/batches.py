"""agent.interfaces.BatchTransport over Zenoh: a packed process's batches, lone robots' states,
batch and robot tokens, and control requests (docs/protocol.md, "Batches")."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable

import zenoh

from agent.interfaces import Run
from agent.protocol.keys import Keys, batch_range, robot_id
from agent.zenoh.hub import Declared, Hub, undeclare

WARM_PUTS, WARM_BYTES = 3, 256 * 1024  # ZenohBatchTransport.warm: two puts warmed the link in the probe


def _withdraw(d: Declared) -> None:
    try:
        undeclare(d)
    except zenoh.ZError:  # the session is closing already
        pass


class ZenohBatchTransport:
    """The Zenoh side of one packed process of runs `runs` (lone robots as (id, id))."""

    def __init__(self, hub: Hub, keys: Keys, runs: Iterable[Run]) -> None:
        self.hub, self.keys = hub, keys
        self.refused: Counter[str] = Counter()  # batch tokens on keys that name no range
        s = hub.session
        self._publishers: dict[Run, tuple[zenoh.Publisher, zenoh.Publisher]] = {}
        self._declared: list[Declared] = []
        self._alone: dict[int, Declared] = {}  # the tokens of the robots between gaps: alive/<id>
        for run in runs:
            lo, hi = run
            # this process's own robots hear each other in memory, never through Zenoh
            state_key, report_key = (
                (keys.state(lo), keys.report(lo))
                if lo == hi
                else (keys.batch(lo, hi), keys.report_batch(lo, hi))
            )
            pubs = (
                s.declare_publisher(state_key, allowed_destination=zenoh.Locality.REMOTE),
                s.declare_publisher(report_key, priority=zenoh.Priority.DATA_LOW),
            )
            self._publishers[run] = pubs
            self._declared.extend(pubs)
        self._subs: dict[str, Callable[[bytes], None]] = {}
        self._robots: set[int] = set()  # robots alone whose states and tokens are watched
        self._on_batch: Callable[[Run, bytes], None] | None = None
        self._on_state: Callable[[int, bytes], None] | None = None
        self._bound: list[tuple[str, Callable[[tuple[str, bool]], None]]] = []

    def bind(
        self,
        on_batch: Callable[[Run, bytes], None],
        on_state: Callable[[int, bytes], None],
        on_run: Callable[[Run, bool], None],
        on_alive: Callable[[int, bool], None],
        on_control: Callable[[int, bytes], None],
    ) -> None:
        self._on_batch, self._on_state = on_batch, on_state

        def run_token(ev: tuple[str, bool]) -> None:
            try:
                run = batch_range(ev[0])
            except ValueError:
                self.refused["batch_token"] += 1
                return
            on_run(run, ev[1])

        def robot_token(ev: tuple[str, bool]) -> None:
            try:
                on_alive(robot_id(ev[0]), ev[1])
            except ValueError:
                pass

        def control(sample: tuple[str, bytes]) -> None:
            try:
                rid = robot_id(sample[0])
            except ValueError:
                return
            on_control(rid, sample[1])

        # Robots alone declare alive/<id>; the robots of a packed process live by its batch token.
        self._bound = [(self.keys.batch_all, run_token), (self.keys.alive_all, robot_token)]
        for key, h in self._bound:
            self.hub.subscribe_alive(key, h)
        self.hub.subscribe_samples(self.keys.control_all, control)

    def _watch(self, key: str, handler: Callable[[bytes], None]) -> None:
        if key not in self._subs:
            self._subs[key] = handler
            self.hub.subscribe(key, handler, remote=True)

    def _unwatch(self, key: str) -> None:
        h = self._subs.pop(key, None)
        if h is not None:
            self.hub.unsubscribe(key, h)

    def watch_run(self, run: Run) -> None:
        on_batch = self._on_batch
        assert on_batch is not None, "bind() first"
        self._watch(self.keys.batch(*run), lambda payload: on_batch(run, payload))

    def unwatch_run(self, run: Run) -> None:
        self._unwatch(self.keys.batch(*run))

    def watch_robot(self, rid: int) -> None:
        on_state = self._on_state
        assert on_state is not None, "bind() first"
        if rid not in self._robots:
            self._robots.add(rid)
            self._watch(self.keys.state(rid), lambda payload: on_state(rid, payload))

    def unwatch_robot(self, rid: int) -> None:
        if rid in self._robots:
            self._robots.discard(rid)
            self._unwatch(self.keys.state(rid))

    def publish_state(self, run: Run, payload: bytes) -> None:
        self._publishers[run][0].put(payload)

    def publish_report(self, run: Run, payload: bytes) -> None:
        self._publishers[run][1].put(payload)

    def announce(self) -> None:
        """A run's batch token, and a robot between gaps its own alive token, as a robot alone in its
        process declares (the access control grants a packed process that much): without it, the
        monitor and the neighbours never saw such a robot come up, and the swarm did not start."""
        live = self.hub.session.liveliness()
        for lo, hi in self._publishers:
            if hi > lo:
                self._declared.append(live.declare_token(self.keys.batch(lo, hi)))
            else:
                self._alone[lo] = live.declare_token(self.keys.alive(lo))

    def warm(self) -> None:
        """WARM_PUTS puts of WARM_BYTES, at each priority the process puts its batches and reports at,
        on its warm key: a session's first large puts through a router stall, up to 17 ms blocked
        and then 9 ms of CPU in put (a probe of two sessions and a router; zenoh 1.10.2, plain TCP too;
        zenoh issue 2044 reports the same of a publisher's first put), and a fresh process's round-0
        and round-1 batches were those puts. Put before the process asks for its readings, long before
        its first round: put just before it, the queue they filled still held them when the first batch
        came. Nobody subscribes to the key, so the router drops them."""
        runs = [run for run in self._publishers if run[1] > run[0]]
        if not runs:  # robots alone put a few hundred bytes a round: nothing to warm
            return
        key, payload = self.keys.warm(*runs[0]), bytes(WARM_BYTES)
        for priority in (zenoh.Priority.DEFAULT, zenoh.Priority.DATA_LOW):
            for _ in range(WARM_PUTS):
                self.hub.session.put(key, payload, priority=priority)

    def gone(self, rid: int) -> None:
        token = self._alone.pop(rid, None)
        if token is not None:  # killed: it is not there any more, as a robot alone's session ends
            _withdraw(token)
        self._declared.append(self.hub.session.liveliness().declare_token(self.keys.gone(rid)))

    def poll(self) -> bool:
        return self.hub.poll()

    def close(self) -> None:
        for rid in list(self._robots):
            self.unwatch_robot(rid)
        for key in list(self._subs):
            self._unwatch(key)
        for key, h in self._bound:
            self.hub.unsubscribe_alive(key, h)
        self._bound = []
        for d in [*self._declared, *self._alone.values()]:
            _withdraw(d)
        self._declared.clear()
        self._alone.clear()
