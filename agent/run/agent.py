"""One robot as an asyncio task: transport -> alpha-synchronizer -> Bellman-Ford node -> transport.

The agent knows its id, the mission and what its sensors say, nothing global. I/O sits behind two
small interfaces (agent/interfaces.py: Transport and Sensors), so the same agent runs over Zenoh, over
the in-memory bus of the tests, and later on a robot with real sensors or a sensor-log replay.

Every handler runs on the event-loop thread (the Zenoh binding hands samples over to the loop first).
A payload that does not decode is counted by its WireError reason and otherwise ignored.
"""

from __future__ import annotations

import asyncio
import bisect
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, cast

import msgpack

from agent.core.models import model_of, model_part
from agent.core.synchronizer import AlphaSynchronizer, SyncConfig
from agent.core.types import Mission, NodeReport, SensorReading
from agent.core.wire import WireError
from agent.interfaces import Actuator, Checked, Sensors, Transport, sensor_refusals
from agent.protocol.messages import QUIET_ROUNDS
from agent.protocol.reports import NODE_PART, ChangeRound, Stats, encode_report
from agent.run.loss import MessageLoss
from agent.run.makeway import MakingWay


class Signer(Protocol):
    """A robot's signed mode (agent/signing/; the cost model's `lone_signer` part)."""

    counters: Counter[str]  # what it refused, by reason

    def open(self, sender: int, payload: Any, near_round: int, near_seq: int) -> Any:
        """The message of sender's envelope; raises WireError."""
        ...

    def step(
        self, node: Any, rnd: int, reading: SensorReading, inbox: dict[int, Any], heard: frozenset[int]
    ) -> tuple[Any, bytes]:
        """The node's step (its claims checked where the model has a rule) and this round's envelope."""
        ...

    def forget(self, keep: frozenset[int]) -> None: ...


class Wake:
    """asyncio.Event for its one waiter, the agent's loop: set after most message bursts, so the
    Event's waiter list and loop checks were a few per cent of a packed process's time. It also sets
    itself at a deadline (arm)."""

    __slots__ = ("_fut", "_set", "_timer", "_timer_at")

    def __init__(self) -> None:
        self._fut: asyncio.Future[None] | None = None
        self._set = False
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = 0.0  # on the caller's clock

    def arm(self, deadline: float | None, now: float) -> None:
        """Set this at `deadline` (on the caller's clock, whose present is `now`), if sooner than
        armed. Deadlines mostly move later (every send pushes the repeat back): a timer armed earlier
        is kept and, if it fires too soon, the loop arms again then, instead of a new timer a round."""
        if deadline is not None and (self._timer is None or deadline < self._timer_at):
            if self._timer is not None:
                self._timer.cancel()
            self._timer_at = deadline
            self._timer = asyncio.get_running_loop().call_later(max(0.0, deadline - now), self._fire)

    def _fire(self) -> None:
        self._timer = None
        self.set()

    def disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def set(self) -> None:
        if not self._set:
            self._set = True
            fut = self._fut
            if fut is not None and not fut.done():
                fut.set_result(None)

    def clear(self) -> None:
        self._set = False

    async def wait(self) -> None:
        if self._set:
            return
        fut = self._fut = asyncio.get_running_loop().create_future()
        try:
            await fut
        finally:
            self._fut = None


class Control(NamedTuple):
    loss: float
    delay: float  # [s]
    seed: int | None
    kill: bool
    stop: bool


def decode_control(payload: bytes, loss: float, delay: float) -> Control | None:
    """A fault-injection command on a robot's control key: {"loss": p, "delay": seconds, "seed": int,
    "stop": bool, "kill": bool}, any subset (what is left out keeps the given loss and delay). None:
    garbage, which the robot counts and otherwise ignores."""
    try:
        m = msgpack.unpackb(payload, raw=False)
        if not isinstance(m, dict):
            raise TypeError("not a map")
        loss = float(m.get("loss", loss))
        delay = float(m.get("delay", delay))
        seed = m.get("seed")
        if not (0.0 <= loss <= 1.0 and 0.0 <= delay < 3600.0):
            raise ValueError("out of range")
        if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
            raise ValueError("seed must be an integer")
    except Exception:  # noqa: BLE001 - garbage on the control key is counted, never raised
        return None
    return Control(loss, delay, seed, bool(m.get("kill")), bool(m.get("stop")))


@dataclass(frozen=True)
class AgentConfig:
    sync: SyncConfig = field(default_factory=SyncConfig)
    report_every: int = 2  # [rounds] an unchanged robot still reports this often: the monitor can
    # only call the swarm settled once every robot has shown a round QUIET_ROUNDS past the last change,
    # so rarer reports make every run end later
    full_every: int = 8  # [rounds] an unchanged node is still reported in full this often: between
    # full reports the short form leaves it out, and an observer that joined late or lost a full
    # report learns the node at the next one
    change_gap: float = 0.01  # [s] a packed process's report batch of changes waits this long after the
    # one before (agent/run/packed/reports.py): a monitor that looks at most every 10 ms needs no more
    start_on_message: bool = True  # a neighbour's state message means the swarm runs: join it


class UnfitMission(ValueError):
    """This agent cannot run the mission it was given (e.g. a model that needs a range scan, without one)."""


class Agent:
    """One robot. `await agent.run()` returns when the robot is removed from the world or stopped.

    The mission's cost model (agent/core/models.py) gives the node, its message's wire form and, in
    signed mode, the kind of signer; the synchronizer, the transport and the sensors are every model's.
    """

    def __init__(
        self,
        rid: int,
        mission: Mission,
        transport: Transport,
        sensors: Sensors,
        config: AgentConfig = AgentConfig(),
        clock: Callable[[], float] = time.monotonic,
        signer: Signer | None = None,
        actuator: Actuator | None = None,
    ) -> None:
        self.id = rid
        self.model = model = model_of(mission)
        # signed mode (agent/signing/material.py): envelopes in and out; the claims checked where the model has a rule
        self.signer = signer
        if signer is not None and not isinstance(signer, model_part(model, lambda p: p.lone_signer)):
            raise ValueError(f"robot {rid}: a {type(signer).__name__} does not sign the {model.name} model")
        self.node = model.node(rid, mission)
        self.sync: AlphaSynchronizer[Any] = AlphaSynchronizer(config.sync)
        self.transport = transport
        self.sensors = sensors
        self.config = config
        self.clock = clock
        self.report: NodeReport | None = None  # the latest, as one cost and next hop (model.best)
        self.plan_report: Any = None  # the latest, as the model's node gave it
        self.ready = asyncio.Event()  # first reading known and neighbours watched
        self.counters: Counter[str] = Counter()
        self.received = 0  # state messages taken (plain ints: counted for every message)
        self.bytes_received = 0
        self.bad: Counter[str] = Counter()  # rejected payloads by WireError reason
        self._wake = Wake()
        self._stop: str | None = None
        self._payload = b""
        self._watched: frozenset[int] = frozenset()
        self._round_nbrs: frozenset[int] = frozenset()
        self._change = ChangeRound()
        self._last_key: tuple[object, ...] | None = None
        self._last_report_round = -1
        self._full_node: tuple[object, ...] | None = None  # NODE_PART of the latest full report
        self._full_round = -1  # and its round
        self._loss = MessageLoss(0.0, rid)  # fault injection: outgoing state messages dropped
        self._delay = 0.0  # fault injection: extra delay before each round's message [s]
        self._round_began: float | None = None
        self._durations: deque[float] = deque(maxlen=64)  # [s] of the latest rounds
        self._durations_sorted: list[float] = []  # the same, sorted: every report quotes the median
        self._reading: SensorReading | None = None  # the reading of the last round, and its ids:
        self._reading_ids: frozenset[int] = frozenset()  # one set while the reading stays the same
        self._planned: SensorReading | None = None  # ... and what it plans on (agent/run/makeway.py)
        self._way = MakingWay(None if actuator is None else lambda _rid: actuator)
        self.on_kill: Callable[[], None] | None = None  # set by a host that can SIGKILL itself

    # --- control from outside --------------------------------------------------------------------------

    def start(self) -> None:
        """The swarm was started: round 0 may run."""
        self.sync.start(self.clock())
        self._wake.set()

    def stop(self, why: str = "stopped") -> None:
        self._stop = why
        self._wake.set()

    def set_mission(self, mission: Mission) -> None:
        """The object measured anew (agent/zenoh/mission.py): the node reclassifies with it from the next round."""
        self.node.set_mission(mission)
        self._wake.set()

    # --- handlers (loop thread) -------------------------------------------------------------------------

    def _on_states(self, items: Sequence[tuple[int, bytes | Checked]]) -> None:
        sync = self.sync
        seq = self.node.seq
        now = self.clock()
        taken = 0
        signer = self.signer
        for sender, payload in items:
            try:
                # seq unwraps near this robot's own: the swarm's seqs differ by a few, and a robot that
                # unwrapped near 0 would read a seq past 127 as old
                if signer is None:
                    assert isinstance(payload, bytes), "an Envelope only comes to a robot in signed mode"
                    msg = self.model.decode(payload, sync.near_round, seq)
                else:
                    msg = signer.open(sender, payload, sync.near_round, seq)
            except WireError as exc:
                self.bad[exc.reason] += 1
                continue
            taken += 1
            self.bytes_received += len(payload) if isinstance(payload, bytes) else len(payload.core)
            sync.on_message(sender, msg, now)
        if not taken:
            return
        self.received += taken
        if not sync.started and self.config.start_on_message:
            sync.start(now)
            self._wake.set()
        elif sync.unblocked:  # waking for every message cost more than the rest of the agent's work
            self._wake.set()

    def _on_alive(self, rid: int, alive: bool) -> None:
        self.sync.on_liveliness(rid, alive, self.clock())
        self._wake.set()

    def _on_sensed(self) -> None:
        reading = self.sensors.reading(self.sync.next_round)
        if reading is None:
            self.stop("removed")
            return
        ids = frozenset(nb.id for nb in reading.neighbors)
        self._watch(self._round_nbrs | ids)  # listen to newcomers already; drop leavers at the boundary
        self.sync.sensed(ids, self.clock())
        self._wake.set()

    def _on_control(self, payload: bytes) -> None:
        """Fault injection (decode_control); `kill` calls on_kill (the host SIGKILLs a one-robot
        process) or else ends the agent as a crashed task would: no further message, its liveliness
        token withdrawn."""
        control = decode_control(payload, self._loss.probability, self._delay)
        if control is None:
            self.bad["control"] += 1
            return
        self._loss.probability, self._delay = control.loss, control.delay
        if control.seed is not None:
            self._loss.reseed(control.seed * 1_000_003 + self.id)
        if control.kill:
            if self.on_kill is not None:
                self.on_kill()
            self.stop("killed")
        elif control.stop:
            self.stop("stopped by control")

    # --- the loop ---------------------------------------------------------------------------------------

    async def run(self) -> str:
        self.transport.bind(self._on_states, self._on_alive, self._on_control)
        self.sensors.bind(self._on_sensed)
        await self.sensors.wait_ready()
        first = self.sensors.reading(0)
        if first is None:
            return "removed"
        if self.model.needs_scan and not first.scan:
            raise UnfitMission(
                f"robot {self.id}: the mission plans with the {self.model.name} model, which needs a range "
                "scan, and this robot's reading has none (docs/scenario-format.md, the scenario's scan)"
            )
        ids = frozenset(nb.id for nb in first.neighbors)
        self._round_nbrs = ids
        # Always, even for no neighbours at all: the transport declares the robot alive once its
        # neighbours are watched, and a robot alone must not stay unannounced.
        self._watched = ids
        self.transport.set_neighbors(ids)
        self.sync.sensed(ids, self.clock())
        self.ready.set()
        sync = self.sync
        while self._stop is None:
            self.transport.poll()
            now = self.clock()
            if sync.ready(now):
                if not await self._step(now):
                    break
                await asyncio.sleep(0)  # one round at a time: let the other agents of the process run
                continue
            if sync.repeat_due(now):
                self.counters["repeats"] += 1
                self._publish(self._payload, now, repeat=True)
            deadline = sync.deadline(now)
            self.transport.expect(sync.blocking(now) if sync.started else self._watched)
            if self.transport.poll():
                continue  # something was held back: look again before sleeping
            self._wake.clear()
            self._wake.arm(deadline, now)
            await self._wake.wait()
        self._wake.disarm()
        return self._stop or "removed"

    async def _step(self, now: float) -> bool:
        sync = self.sync
        reading = self.sensors.reading(sync.next_round)
        if reading is None:
            self._stop = "removed"
            return False
        if reading is not self._reading:
            self._reading = reading
            self._reading_ids = frozenset(nb.id for nb in reading.neighbors)
            self._planned = self._way.planned(self.id, reading)
        reading = self._planned or reading
        ids = self._reading_ids
        self._round_nbrs = ids
        self._watch(ids)
        rnd, inbox = sync.advance(now, ids)
        if self._round_began is not None:
            self._add_duration(now - self._round_began)
        self._round_began = now
        signer = self.signer
        if signer is None:
            report, msg = self.node.step(rnd, reading, inbox)
            self._payload = self.model.encode(msg)
        else:
            report, self._payload = self._signed_step(signer, rnd, reading, inbox, ids)
        if self.node.refuted:  # offers whose claimed class our own readings refute (witness.py)
            self.bad["class_witness"] += self.node.refuted
        if self.node.theta_refuted:  # ... or whose theta_d
            self.bad["theta_witness"] += self.node.theta_refuted
        if self._delay:
            await asyncio.sleep(self._delay)
            now = self.clock()
        self._publish(self._payload, now)
        self.counters["rounds"] += 1
        self._report(report)
        return True

    def _signed_step(
        self, signer: Signer, rnd: int, reading: SensorReading, inbox: dict[int, Any], heard: frozenset[int]
    ) -> tuple[Any, bytes]:
        """The node's step in signed mode and its envelope: the signer checks what the model's claim
        rule asks of the inbox (agent/signing/material.py)."""
        return signer.step(self.node, rnd, reading, inbox, heard)

    def _publish(self, payload: bytes, now: float, *, repeat: bool = False) -> None:
        self.sync.sent(now, repeat=repeat)
        if self._loss.lost():
            self.counters["lost"] += 1
            return
        self.counters["sent"] += 1
        self.transport.publish_state(payload)

    def _add_duration(self, d: float) -> None:
        if len(self._durations) == self._durations.maxlen:
            del self._durations_sorted[bisect.bisect_left(self._durations_sorted, self._durations[0])]
        self._durations.append(d)
        bisect.insort(self._durations_sorted, d)

    def _report(self, report: Any) -> None:
        self.plan_report = report
        self.report = self.model.best(report)
        changed = self._change.see(report)
        key = (report.cls, *self._change.state, report.theta_d, report.neighbors)
        r = report.round
        if (
            key != self._last_key
            or r - self._last_report_round >= self.config.report_every
            or r == changed + QUIET_ROUNDS
        ):
            self._last_key = key
            self._last_report_round = r
            node = cast(
                "tuple[object, ...]", report[NODE_PART]
            )  # gamma and hops count too: they are in the report, not the key
            if node != self._full_node or r - self._full_round >= self.config.full_every:
                self._full_node, self._full_round = node, r
                base = None
            else:
                base = self._full_round
            self.transport.publish_report(
                encode_report(
                    report,
                    changed=changed,
                    sense_version=self.sensors.version,
                    stats=self.statistics(),
                    base=base,
                )
            )

    def _watch(self, ids: frozenset[int]) -> None:
        if ids is not self._watched and ids != self._watched:
            self._watched = ids
            self.transport.set_neighbors(ids)
            if self.signer is not None:
                self.signer.forget(ids)

    def statistics(self) -> Stats:
        """The counters a report carries (its round is the report's own)."""
        s = self.sync.counters
        c = self.counters
        bad = self.bad
        if self.signer is not None and self.signer.counters:
            bad = Counter(bad)
            bad.update(self.signer.counters)
        process_refused = self.transport.refused()
        if process_refused:  # this robot reports its process's refusals too
            bad = Counter(bad) if bad is self.bad else bad
            bad.update(process_refused)
        sensed_refused = sensor_refusals(self.sensors)
        if sensed_refused:
            bad = Counter(bad) if bad is self.bad else bad
            bad.update(sensed_refused)
        durations = self._durations_sorted
        # tuple.__new__: Stats(...) without its Python-level __new__, a large part of this otherwise, and
        # no round() to 3 digits (the monitor rounds the one median it prints); Counter.get() because a
        # missing key goes through a Python __missing__
        return tuple.__new__(
            Stats,
            (
                c.get("sent", 0),
                c.get("repeats", 0),
                c.get("lost", 0),
                self.received,
                self.bytes_received,
                sum(bad.values()) if bad else 0,
                s.get("duplicate", 0),
                s.get("stale", 0),
                s.get("dropped_timeout", 0),
                s.get("dropped_liveliness", 0),
                s.get("rejoined", 0),
                s.get("jumps", 0),
                1000 * durations[len(durations) // 2] if durations else None,
                dict(bad) if bad else None,
            ),
        )
