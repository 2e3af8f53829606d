"""The two small interfaces an agent's I/O sits behind, and the handler types they call.

- Transport: publish this robot's state and report; watch exactly the given neighbours' states and
  liveliness; deliver incoming payloads by calling the handlers given to bind().
- Sensors: the robot's latest SensorReading (own frame); call the bound handler when it changes.
- Actuator: take the robot to a goal pose of its own frame (making way for the carried object).

Implementations: agent/zenoh/transport.py and agent/run/memnet.py (Transport); agent/zenoh/world_sensors.py,
agent/zenoh/ros_sensors.py, agent/run/replay.py and sim_world/local_sensors.py (Sensors). Every handler runs on the event-loop thread.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Protocol

from agent.core.types import SensorReading


class Checked(Protocol):
    """In signed mode, a packed neighbour's row as the envelope its robot would have sent alone, made
    and checked by the process's StateBus (agent/zenoh/statebus.py): its model's envelope
    (agent/signing/envelope.py Envelope for the models over robots), whose signer opens it."""

    @property
    def core(self) -> bytes:
        """The signed core it stands for."""
        ...


# A burst of (sender id, payload): the bytes a robot sent, or in signed mode a packed neighbour's Checked row.
StateHandler = Callable[[Sequence[tuple[int, "bytes | Checked"]]], None]
AliveHandler = Callable[[int, bool], None]  # (robot id, token present)
ControlHandler = Callable[[bytes], None]


class Transport(Protocol):
    """What one agent needs from the network."""

    def bind(self, on_states: StateHandler, on_alive: AliveHandler, on_control: ControlHandler) -> None:
        """Where incoming states, liveliness changes and control requests go (called once). States come
        in bursts, in arrival order: a packed process receives a few hundred at once, and one call per
        robot and burst instead of one per message was the largest saving left in its receive path."""

    def set_neighbors(self, ids: Iterable[int]) -> None:
        """Watch exactly these robots' states and liveliness tokens (existing tokens are reported)."""

    def publish_state(self, payload: bytes) -> None: ...

    def publish_report(self, payload: bytes) -> None: ...

    def expect(self, ids: Iterable[int]) -> None:
        """A hint: only these neighbours' messages are awaited now. A transport may hold back the others
        until the next poll() (the Zenoh one does, to wake the process once per round, not per message)."""

    def poll(self) -> bool:
        """Deliver whatever the transport holds back; True if it delivered anything."""

    def refused(self) -> Mapping[str, int] | None:
        """Payloads the transport refused before any robot saw them, by reason, if this robot is the
        one that reports them for its process (a packed process's bad batches); else None."""

    def close(self) -> None:
        """Stop watching and withdraw this robot's liveliness token."""


class Sensors(Protocol):
    """Where the robot's readings come from: the world service, hardware, or a replayed log."""

    version: int | None  # version of the latest reading, if the source numbers them

    async def wait_ready(self) -> None:
        """Until the first reading is known."""

    def reading(self, round_no: int) -> SensorReading | None:
        """The reading to use for round round_no; None once the robot is no longer part of the world."""

    def bind(self, on_change: Callable[[], None]) -> None:
        """Call on_change (on the loop thread) whenever a newer reading is available."""

    def close(self) -> None: ...


class Actuator(Protocol):
    """Where a robot's own motion goes: it asks to be taken to a goal pose in its own frame (where it
    stands now, x ahead), and later readings show where it got to. In simulation the world moves it
    (sim_world/local_actuator.py: journaled like any change of the world); a real robot hands the goal
    to its navigation stack (docs/transport.md, "Making way": a ROS 2 NavigateToPose goal in base_link)."""

    def move_to(self, x: float, y: float, heading: float) -> None:
        """Ask to be taken to (x [m], y [m], heading [rad]) of the robot's own frame now; returns at once."""


def sensor_refusals(sensors: object) -> Mapping[str, int]:
    """What a sensors binding refused of its input, by reason, for the robots' reports (bad_reasons):
    a binding that reads a source it cannot trust (agent/zenoh/ros_sensors.py: a ROS 2 driver's
    samples) has a refused() method; the others refuse nothing a robot should count."""
    refused = getattr(sensors, "refused", None)
    return refused() if callable(refused) else {}


class BulkSensors(Protocol):
    """The readings of all the robots one packed process hosts, from one source (agent/run/packed/loop.py)."""

    @property
    def versions(self) -> Mapping[int, int]:
        """Per robot, the version of its latest reading."""

    async def wait_ready(self) -> None:
        """Until every robot's first reading is known."""

    def readings(self) -> Mapping[int, SensorReading | None]:
        """The latest reading of every robot; None for one no longer part of the world."""

    def bind(self, on_change: Callable[[set[int]], None]) -> None:
        """Call on_change(ids) (on the loop thread) when newer readings of those robots are available."""

    def close(self) -> None: ...


Run = tuple[int, int]  # robots lo..hi of one packed process's batch; (id, id) for a robot alone


class BatchTransport(Protocol):
    """What a packed process (agent/run/packed/loop.py) needs from the network: its runs' batches out, the
    batches and lone robots' states it watches in, and who is alive."""

    @property
    def refused(self) -> Mapping[str, int]:
        """What the transport refused before the process saw it, by reason."""

    def bind(
        self,
        on_batch: Callable[[Run, bytes], None],
        on_state: Callable[[int, bytes], None],
        on_run: Callable[[Run, bool], None],
        on_alive: Callable[[int, bool], None],
        on_control: Callable[[int, bytes], None],
    ) -> None:
        """Where watched batches and states, batch tokens (any run's), robot tokens (of robots alone)
        and control requests for the process's own robots go. Called once, first."""

    def watch_run(self, run: Run) -> None: ...

    def unwatch_run(self, run: Run) -> None: ...

    def watch_robot(self, rid: int) -> None: ...

    def unwatch_robot(self, rid: int) -> None: ...

    def publish_state(self, run: Run, payload: bytes) -> None:
        """One of the process's own runs: its batch, or (id, id) a lone robot's state message."""

    def publish_report(self, run: Run, payload: bytes) -> None: ...

    def announce(self) -> None:
        """Declare the batch tokens of the process's runs: its robots are ready and alive."""

    def warm(self) -> None:
        """Long before the first round: whatever makes the transport's first batches as quick as the
        next ones (over Zenoh, a few large puts nobody hears; in memory, nothing)."""

    def gone(self, rid: int) -> None:
        """Robot rid of the process no longer runs (killed), though its run's token stays."""

    def poll(self) -> bool:
        """Deliver whatever the transport holds back; True if it delivered anything."""

    def close(self) -> None: ...
