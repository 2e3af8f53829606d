"""The swarm as an observer sees it: the world's ground truth, every robot's latest report, liveliness.

SwarmView is the model the monitor and the observer share; `watch` feeds it from Zenoh. An observer
is not a robot: it reads world/truth (the scenario and every change applied since) to place the
robots' own-frame reports in the global frame, and sim_world.convergence judges when they settled.
A robot's Report also holds its model's own report where that says more than `node` (`plan`, with
`node` its best: the model's report_form), which the result and a model's judge read.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from typing import TYPE_CHECKING, Any

import msgpack
import numpy as np

from agent.protocol.keys import Keys, batch_range, robot_id
from agent.protocol.messages import QUIET_ROUNDS, MessageError, decode_batch
from agent.protocol.report_batch import (
    ReportBatch,
    decode_report_batch,
    is_report_batch,
    own_reports,
)
from agent.protocol.reports import Report, decode_report
from agent.zenoh.hub import Hub
from deploy.observe.held import expected_versions, held, totals_of
from deploy.observe.pace import RoundPace
from deploy.observe.packed_view import PackedReport, Source
from sim_world import convergence
from sim_world.scenario import Scenario
from sim_world.service import apply_op, world_from_truth
from sim_world.world import World

if TYPE_CHECKING:
    from deploy.observe.signed.state import StateCheck


class SwarmView:
    """What the observer knows: the world's ground truth, every robot's latest report and liveliness."""

    def __init__(self, truth: dict[str, Any], quiet: int = QUIET_ROUNDS) -> None:
        self.quiet = quiet
        self.reports: dict[int, Report | PackedReport] = {}
        self._sources: dict[tuple[int, int], Source] = {}
        self.alive: set[int] = set()
        self._runs: set[tuple[int, int]] = set()  # of packed processes with a batch token
        self.gone: set[int] = set()  # robots their processes declared gone
        self._run_alive: set[int] | None = None  # their robots but the gone ones, made when asked
        # Refused reports and report batches by reason: "report" (malformed, or naming another robot),
        # "report_key" (a key that names no robot), "batch" (a batch undecodable or on a bad key),
        # "batch_entry" (an entry for a robot outside its batch's range), "report_round" (a report or
        # batch whose round runs ahead of its source's pace, deploy/observe/pace.py), "signed_state" (a
        # report the robot's signed state contradicts, deploy/observe/signed/state.py).
        self.refused: Counter[str] = Counter()
        self.pace = RoundPace()
        self.check: StateCheck | None = None  # given a roster: reports held against the signed state
        self.unresolved_reports = 0  # short reports of a robot whose full report this view has not got
        # Robots whose latest report was such a short one: what this view holds of them (if anything)
        # is older than what they said, until their next full report (packed robots: Source.unresolved).
        self.unresolved: set[int] = set()
        self.last_report_at = 0.0
        self.last_change_at = 0.0  # [s, loop time] when a report last brought a change
        # the live robots' connected groups: their ids group after group, each group's size
        self._components: tuple[Any, tuple[list[int], list[int]]] = (None, ([], []))
        self._scenario_json: Any = None  # the scenario as the truth gives it, to tell a new world
        self._applied = 0  # how many of the truth's changes self.world has
        self.scenario: Scenario
        self.world: World
        self.truth: dict[str, Any]
        self.object: dict[str, Any] | None = None  # the carried object's latest record (world/events)
        self.set_truth(truth)

    def set_truth(self, truth: dict[str, Any]) -> None:
        """A newer world/truth. The scenario is parsed once; only the changes not yet applied are."""
        if truth["scenario"] != self._scenario_json or len(truth["ops"]) < self._applied:
            self.world = world_from_truth(truth)  # another world: parse its scenario
            self.scenario = self.world.scenario
            self._scenario_json = truth["scenario"]
        else:
            for op in truth["ops"][self._applied :]:
                apply_op(self.world, op)
        self._applied = len(truth["ops"])
        self.truth = truth
        self.on_object(truth.get("object"))

    def on_object(self, record: dict[str, Any] | None) -> None:
        """The carried object's record, from a truth or an announcement: the latest round's is kept."""
        if not isinstance(record, dict) or not isinstance(record.get("round"), int):
            return
        if self.object is None or record["round"] >= self.object["round"]:
            self.object = record

    def on_sense_versions(self, flat: list[Any]) -> None:
        """Readings changed without a change of the world's ops ([id, version, ...]: the carried
        object's), so that the judge knows which reading each robot's report must name."""
        sv = self.truth["sv"]
        for rid, version in zip(flat[::2], flat[1::2], strict=False):
            if type(rid) is int and type(version) is int and version > sv.get(rid, -1):
                sv[rid] = version

    def world_now(self) -> World:
        """A world of its own in the state of the latest truth, for a caller that changes it."""
        world = World(self.scenario)
        for op in self.truth["ops"]:
            apply_op(world, op)
        return world

    def on_report(self, rid: int, payload: bytes, now: float) -> None:
        """A report that came on robot rid's key (report/<rid>, or its entry in a batch). A malformed
        one, or one that names another robot, is counted in refused["report"] and otherwise ignored; so
        is a short one whose full report this view has not got, in unresolved_reports, and the robot is
        unresolved until a report of it can be read again."""
        prev = self.reports.get(rid)
        try:
            rep = decode_report(payload, rid, prev if type(prev) is Report else None)
        except MessageError:
            self.refused["report"] += 1
            return
        if rep is None:
            self.unresolved_reports += 1
            self.unresolved.add(rid)
            return
        if not self.pace.admits(rid, rep.round, now):
            self.refused["report_round"] += 1
            return
        if self.check is not None and self.check.contradicts(rid, rep):
            self.refused["signed_state"] += 1
            return
        self.update(rid, rep, now)

    def forget(self, rid: int) -> None:
        """Drop what this view holds of robot rid's reports: the agent that sent them is gone and another
        takes its place (a rogue's liar), whose own reports are the ones to judge it by."""
        self.reports.pop(rid, None)
        self.unresolved.discard(rid)
        self.pace.forget(rid)
        if self.check is not None:
            self.check.forget(rid)

    def drop(self, ids: list[int]) -> bool:
        """Drop (and count) these robots' reports, which their signed state contradicts: a packed one
        is unresolved until its process's next full report batch. True if one was held."""
        reps = [r for r in map(self.reports.pop, ids, [None] * len(ids)) if r is not None]
        for rep in reps:
            self.refused["signed_state"] += 1
            if type(rep) is PackedReport:
                rep.unresolve()
        return bool(reps)

    def update(self, rid: int, rep: Report, now: float) -> None:
        """Robot rid's decoded report: taken unless older than the one held."""
        prev = self.reports.get(rid)
        if prev is None or rep.round >= prev.round:
            self.pace.took(rid, rep.round, now)
            self.unresolved.discard(rid)
            self.reports[rid] = rep
            if self.check is not None:
                self.check.took(rid, rep)
            self.last_report_at = now
            if prev is None or rep.changed != prev.changed:
                self.last_change_at = now  # the tree as it stands was complete from here on

    def on_report_batch(self, lo: int, hi: int, batch: ReportBatch, now: float) -> None:
        """A report batch from the packed process of robots lo..hi. Every hosted robot this view is
        sure of moves to the batch's round. Rows are taken when they changed, and all of a full batch
        when this view is not in step with the process (a batch lost, or the first one it gets) or
        still has unresolved robots of it. Out of step, the hosted robots without a row are unresolved
        until the next full batch.
        Python work is per row taken; the rest is numpy."""
        key = (lo, hi)
        src = self._sources.get(key)
        if src is None:
            src = self._sources[key] = Source(lo, hi)
        if src.round is not None and batch.round <= src.round:
            return  # late or repeated
        if not self.pace.admits(key, batch.round, now):
            self.refused["report_round"] += 1
            return
        self.pace.took(key, batch.round, now)
        # `prev` is the batch's base: every row that changed since that round is in it
        in_step = src.round is not None and batch.prev <= src.round
        catch_up = batch.full and (not in_step or bool(src.unresolved.any()))
        take = len(batch.ids) if catch_up else batch.n
        at = batch.ids[:take] - lo
        if not in_step:
            src.unresolved[batch.hosted - lo] = True
        src.unresolved[at] = False
        moved = bool(np.any(src.changed[at] != batch.changed[:take]))
        src.changed[at] = batch.changed[:take]
        src.reachable[at] = ~np.isnan(batch.cost[:take])
        src.sense_version[at] = batch.sense_version[:take]
        src.round, src.stats, src.lists = batch.round, batch.stats, None
        hosted = batch.hosted - lo
        src.rounds[hosted[~src.unresolved[hosted]]] = batch.round
        moved |= self._take_rows(src, batch, take)
        if self.check is not None:
            self.drop(self.check.on_report_batch(batch, take, hosted[~src.unresolved[hosted]] + lo))
        if not in_step:
            self.unresolved_reports += int(src.unresolved[hosted].sum())
        self.last_report_at = now
        if moved:
            self.last_change_at = now

    def _take_rows(self, src: Source, batch: ReportBatch, take: int) -> bool:
        """Take the first `take` rows (their NodeReports built when read); True if one of them is a
        robot new here."""
        src.take(batch, take)
        fresh = False
        reports, unresolved, entries, lo = self.reports, self.unresolved, src.entries, src.lo
        ids = batch.ids[:take].tolist()
        for rid in [
            i
            for i, rep in zip(ids, map(reports.get, ids), strict=True)
            if rep is None or rep is not entries[i - lo]
        ]:
            entry = entries[rid - lo]
            if entry is None:
                entry = entries[rid - lo] = PackedReport(src, rid)
            reports[rid] = entry
            fresh = True
            if unresolved:  # a robot that sent its own reports before
                unresolved.discard(rid)
        for r in own_reports(batch, take):
            src.plans[r.id - src.lo] = r
        return fresh

    @property
    def bad_reports(self) -> int:
        """Reports and report batches refused, whatever the reason."""
        return sum(self.refused.values())

    def _unresolved(self) -> set[int]:
        out = set(self.unresolved)
        for src in self._sources.values():
            out.update((np.flatnonzero(src.unresolved) + src.lo).tolist())
        return out

    def unresolved_live(self) -> list[int]:
        """Live robots whose state this view has not resolved (their full report was lost to it)."""
        unresolved = self._unresolved()
        return [i for i in self.live() if i in unresolved]

    def on_alive(self, key: str, present: bool) -> None:
        try:
            rid = robot_id(key)
        except ValueError:
            return
        (self.alive.add if present else self.alive.discard)(rid)

    def on_run_token(self, key: str, present: bool) -> None:
        """A packed process's batch token: its robots live by it (docs/protocol.md, "Batches")."""
        try:
            run = batch_range(key)
        except ValueError:
            self.refused["batch_token"] += 1
            return
        if present:
            self._runs.add(run)
        else:
            self._runs.discard(run)
        self._run_alive = None

    def on_gone(self, key: str, present: bool) -> None:
        """A packed process's token for a robot it no longer runs (killed)."""
        try:
            rid = robot_id(key)
        except ValueError:
            return
        (self.gone.add if present else self.gone.discard)(rid)
        self._run_alive = None

    def _alive_in_runs(self) -> set[int]:
        if self._run_alive is None:
            out: set[int] = set()
            for lo, hi in self._runs:
                out.update(range(lo, hi + 1))
            self._run_alive = out - self.gone
        return self._run_alive

    def live(self) -> list[int]:
        """Robots of the world whose agent is alive: it holds a liveliness token, or its packed
        process holds its batch token and has not declared it gone."""
        in_runs = self._alive_in_runs()
        alive = self.alive
        return [i for i in self.world.robot_ids() if i in alive or i in in_runs]

    def last_change(self) -> int:
        live = self.live()
        return max((self.reports[i].changed for i in live if i in self.reports), default=0)

    def components(self) -> tuple[list[int], list[int]]:
        """Connected groups of live robots in the world's current neighbour graph: their ids group
        after group, and each group's size (sim_world/links.py Links.groups)."""
        live = self.live()
        key = (self.truth.get("version"), tuple(live))
        if self._components[0] != key:
            ids, sizes = self.world.links().groups(np.array(live, np.int64))
            self._components = (key, (ids.tolist(), sizes.tolist()))
        return self._components[1]

    def converged(self, since: int = 0) -> bool:
        """Settled (sim_world.convergence.converged, over columns: converged_columns); `since` is a
        round before which nothing counts (an event), applied to each group of robots whose rounds
        have reached it."""
        ids, sizes = self.components()
        h = held(self.reports, self._sources.values(), ids)
        expected = expected_versions(self.truth["sv"], ids)
        return convergence.converged_columns(
            h.present, h.round, h.changed, h.sense_version, expected, sizes, since=since, rounds=self.quiet
        )

    def blockers(self, since: int = 0) -> list[str]:
        """Why converged(since) is False, robot by robot (for the log of a run that gave up)."""
        return convergence.blockers(
            self.reports, self.live(), self.truth["sv"], since=since, rounds=self.quiet
        )

    def status(self) -> dict[str, Any]:
        live = self.live()
        h = held(self.reports, self._sources.values(), live)  # the live robots' reports, as columns
        rounds, changed = h.round[h.present], h.changed[h.present]
        start = self.scenario.start
        path_cost = self.reports[start].node.cost if start in self.reports else None
        return {
            "robots": len(self.world.robot_ids()),
            "alive": len(live),
            "reported": int(h.present.sum()),
            "round": int(rounds.max()) if len(rounds) else -1,
            "min_round": int(rounds.min()) if len(rounds) else -1,
            "last_change": int(changed.max(initial=0)),  # last_change()
            "settled": int((rounds >= changed + self.quiet).sum()),  # convergence.quiet, each its own
            "reachable": int(h.reachable[h.present].sum()),
            "path_cost": path_cost,
            "unresolved": len(self._unresolved().intersection(live)),
            "bad_messages": sum(s.bad for s in h.stats) + self.bad_reports,
            "refused_reports": dict(self.refused),
        }

    def totals(self) -> dict[str, Any]:
        h = held(self.reports, self._sources.values(), self.live())
        return totals_of(h.stats, self.refused, len(self.unresolved_live()))

    def plan_reports(self, among: set[int]) -> dict[int, Any]:
        """The reports of the robots `among` as their model's nodes gave them: the model's own where
        it says more than one cost per robot (its report form's), else the node's."""
        out: dict[int, Any] = {}
        for i in among:
            r = self.reports.get(i)
            if r is not None:
                out[i] = r.node if r.plan is None else r.plan
        return out

    def result(
        self,
        *,
        converged: bool,
        wall_s: float,
        status: str | None = None,
        reason: str | None = None,
        totals: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """result.json of what this view holds; `totals` if the caller took them already."""
        from sim_world.result import build_result

        totals = self.totals() if totals is None else totals
        ids = set(self.world.robot_ids())
        return build_result(
            self.world,
            self.plan_reports(ids),
            converged=converged,
            rounds=self.last_change(),
            messages=totals["messages"],
            bytes_sent=totals["bytes"],
            wall_s=wall_s,
            transport="zenoh",
            status=status,
            reason=reason,
            totals=totals,
        )


def unpack_news(payload: bytes) -> tuple[dict[str, Any] | None, list[Any]]:
    """The op of a world/events announcement and its "sv" ([id, version, ...]: readings the carried
    object changed; empty without); (None, []) for one that does not decode as one."""
    try:
        news = msgpack.unpackb(payload, raw=False)
        op, sv = news.get("op"), news.get("sv", [])
    except (ValueError, TypeError, AttributeError, msgpack.UnpackException):
        return None, []
    return (op, sv if isinstance(sv, list) else []) if isinstance(op, dict) else (None, [])


def watch(
    hub: Hub, keys: Keys, view: SwarmView, wake: asyncio.Event, refresh: asyncio.Event | None = None
) -> None:
    """Feed every agent's reports and liveliness into `view`, waking `wake` on each; with `refresh`,
    also set it (and wake) whenever the world announces a change (its truth is to be read again)."""
    loop = asyncio.get_running_loop()
    if refresh is not None:
        world_changed = refresh

        def on_world_change(payload: bytes) -> None:
            # the object's pose is announced whole each round it moves: taken as it is, the truth not
            # read again for it (at 100,000 robots a truth is megabytes)
            op, sv = unpack_news(payload)
            if op is not None and op.get("op") == "object":
                view.on_object(op)
                view.on_sense_versions(sv)
            else:
                world_changed.set()
            wake.set()

        hub.subscribe(keys.events, on_world_change)

    def on_report(item: tuple[str, bytes]) -> None:
        try:
            rid = robot_id(item[0])
        except ValueError:
            view.refused["report_key"] += 1
            return
        view.on_report(rid, item[1], loop.time())
        wake.set()

    def on_alive(item: tuple[str, bool]) -> None:
        view.on_alive(*item)
        wake.set()

    def on_report_batch(item: tuple[str, bytes]) -> None:
        """Either a packed process's columnar report batch or an [id, report, ...] array."""
        key, payload = item
        batch: ReportBatch | None = None
        entries: list[tuple[int, bytes]] = []
        try:
            lo, hi = batch_range(key)
            if is_report_batch(payload):
                batch = decode_report_batch(payload, lo, hi)
                refused = batch.refused
            else:
                entries, refused = decode_batch(payload, lo, hi)
        except (MessageError, ValueError):
            view.refused["batch"] += 1
            return
        if refused:
            view.refused["batch_entry"] += refused
        now = loop.time()
        if batch is not None:
            view.on_report_batch(lo, hi, batch, now)
        for rid, p in entries:
            view.on_report(rid, p, now)
        wake.set()

    hub.subscribe_samples(keys.report_all, on_report)
    hub.subscribe_samples(keys.report_batch_all, on_report_batch)
    hub.subscribe_alive(keys.alive_all, on_alive)

    def on_run_token(item: tuple[str, bool]) -> None:
        view.on_run_token(*item)
        wake.set()

    hub.subscribe_alive(keys.batch_all, on_run_token)

    def on_gone(item: tuple[str, bool]) -> None:
        view.on_gone(*item)
        wake.set()

    hub.subscribe_alive(keys.gone_all, on_gone)
