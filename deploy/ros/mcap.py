"""MCAP recordings of a run: `swarmpath run ... --mcap FILE` and `swarmpath export DIR --mcap FILE`.

rosbags' rosbag2 writer makes the file (profile ros2, schemas ros2msg, messages cdr, the rosbag2
metadata inside it), so Foxglove, Lichtblick, PlotJuggler and `ros2 bag play` open it. Round r of the
run is logged at start + r * round_s: the simulated rounds mapped to wall time, one recording as long
as the run took in rounds however fast this machine stepped them.

The writer makes a bag folder; the recording is its one .mcap file, renamed onto FILE once complete,
so a reader never sees half a recording and a failed run leaves an earlier FILE as it was (outside
the run's --out folder, which a run clears first).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from deploy.ros.frames import Frame, Framer, folder_frames
from sim_world.scenario import Scenario
from sim_world.world import World

ROUND_S = 0.1  # [s] of log time per round, by default
INSTALL_HINT = "the ROS output needs the optional extra `ros`: pip install -e '.[ros]'"


class TargetError(ValueError):
    """FILE cannot be a recording (a folder, or a folder that cannot be made)."""


def check_target(path: Path) -> None:
    """Refuse, before anything runs, a FILE that no recording can be renamed onto; and say so at once
    if rosbags is missing."""
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise TargetError(INSTALL_HINT) from None
    if path.is_dir():
        raise TargetError(
            f"--mcap {path}: is a folder; give the recording's file name, e.g. {path / 'run.mcap'}"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TargetError(f"--mcap {path}: cannot make its folder: {exc.strerror}") from None


class Recording:
    """One MCAP file being written: `add` frames in round order, then `close` (or `abort`)."""

    def __init__(self, path: Path, scenario: Scenario, start_ns: int, round_s: float = ROUND_S) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        from deploy.ros.messages import Builder

        self.path = path
        self.builder = Builder(scenario)
        self.start_ns = start_ns
        self.round_ns = round(round_s * 1e9)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        # the bag's folder is named so that its file, and the metadata inside that names it, is FILE's
        self._name = path.name.removesuffix(".mcap")
        self._writer = Writer(self._tmp / self._name, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._conns: dict[str, Any] = {}
        self.count = 0
        self.last_ns = start_ns

    def add(self, frame: Frame) -> None:
        stamp = self.start_ns + frame.round * self.round_ns
        for m in self.builder.messages(frame, stamp):
            conn = self._conns.get(m.topic)
            if conn is None:
                conn = self._conns[m.topic] = self._writer.add_connection(
                    m.topic, m.msgtype, typestore=self.builder.ts
                )
            self._writer.write(conn, stamp, self.builder.serialize(m))
            self.count += 1
        self.last_ns = stamp

    def close(self) -> None:
        """Finish the file and rename it onto the recording's path."""
        self._writer.close()
        try:
            os.replace(self._tmp / self._name / f"{self._name}.mcap", self.path)
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def abort(self) -> None:
        try:
            self._writer.close()
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)


class LiveRecorder:
    """A memory run's recording, round by round (run_memory's `watch`): a frame for every round in
    which a robot's state or the world changed."""

    def __init__(self, path: Path, world: World, round_s: float = ROUND_S) -> None:
        self.recording = Recording(path, world.scenario, time.time_ns(), round_s)
        self.framer = Framer(world)
        self._version = -1

    def watch(self, swarm: Any, stats: Any) -> None:
        world = swarm.world
        if stats.changed or world.version != self._version or not self.recording.count:
            self._version = world.version
            self.recording.add(self.framer.frame(world, swarm.reports, stats.round))

    def watch_carried(self, swarm: Any, carrying: Any) -> None:
        """carry_memory's `watch`: a frame every round (the object moves every round, and robots make
        way), with the object where the transport (sim_world/transport/carried.py Carrying) has it."""
        self.recording.add(
            self.framer.frame(swarm.world, swarm.reports, swarm.round, carried=carried_now(carrying))
        )

    def finish(self, world: World, reports: Any, round_: int, carrying: Any = None) -> None:
        """The run's last frame (the reports result.json is written from) and the file."""
        last = max(round_, self._last_round())
        carried = None if carrying is None else carried_now(carrying)
        self.recording.add(self.framer.frame(world, reports, last, carried=carried))
        self.recording.close()

    def _last_round(self) -> int:
        return (self.recording.last_ns - self.recording.start_ns) // self.recording.round_ns


def carried_now(carrying: Any) -> dict[str, Any] | None:
    """A transport's object as the world service's record has it (sim_world/transport/record.py), after
    its last round; None before it set off."""
    state = carrying.state
    if state is None or not carrying.poses:
        return None
    r, x, y, theta = carrying.poses[-1]
    out = {"op": "object", "round": r, "pose": [x, y, theta], "status": state.status.value}
    return out | ({"reason": state.reason} if state.reason else {})


def export(folder: Path, path: Path, round_s: float = ROUND_S) -> Recording:
    """The recording of a finished run's folder (frames.folder_frames), its last round logged when its
    result.json was written."""
    world, frames = folder_frames(folder)
    end_ns = (folder / "result.json").stat().st_mtime_ns
    start_ns = max(end_ns - frames[-1].round * round(round_s * 1e9), 0)
    rec = Recording(path, world.scenario, start_ns, round_s)
    try:
        for frame in frames:
            rec.add(frame)
    except BaseException:
        rec.abort()
        raise
    rec.close()
    return rec


def export_command(args: argparse.Namespace, say: Callable[[str], None] = print) -> int:
    try:
        check_target(args.mcap)
        rec = export(args.dir, args.mcap, args.round_time)
    except (TargetError, ValueError) as exc:
        print(f"swarmpath export: {exc}", file=sys.stderr)
        return 2
    seconds = (rec.last_ns - rec.start_ns) / 1e9
    say(f"wrote {args.mcap}: {rec.count} messages over {seconds:.1f} s of log time")
    return 0
