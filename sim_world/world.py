"""The world model: the only holder of ground truth (global poses, obstacles, door states).

Robots never see this object; they get SensorReadings, which are in their own frame (reading note 6).
The rules, which an independent implementation must reproduce:

- O = union of the obstacle polygons and the CLOSED door polygons; open doors are free space. The outer
  walls (the boundary of the bounds rectangle) are obstacles for d_min only, never for line of sight.
- j is a neighbour of i when j != i is live, hypot(dx, dy) <= comm_range and the segment p_i-p_j does
  not intersect O (shapely `intersects`: touching blocks). The segment is always built from the lower
  id to the higher one, so the relation is symmetric even in degenerate touching cases.
- d_min = distance from p_i to the nearest point of O or of the walls (0 inside or on O). On a tie the
  obstacle point wins over a wall point, and walls are tried in the order left, right, bottom, top.
- Angles are wrapped to [-pi, pi).
- The range scan (only with a `sensing.scan` block: B beams, maximum range R, noise sigma, seed):
  beam k looks along bearing 2*pi*k/B in the robot's own frame (global angle heading + 2*pi*k/B);
  its true value is the distance from p_i to the first point of O or of the walls on that ray, R
  if there is none within R, and 0 for a robot inside or on O. The walls count here, as for d_min.
  Noise is added to the beams whose true value is below R (a beam that saw nothing reads exactly R):
  sigma * g with g a standard Gaussian drawn by Box-Muller from two counter-hashed uniforms,
  seeded by (seed, the world's epoch, robot id, beam) (`_gaussian`), g truncated to SCAN_NOISE_SIGMAS,
  the sum clipped to [0, R]. So a robot's noise stays the same while its surroundings do, and a new
  epoch (a restarted world service) draws it anew.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from agent.core.types import SCAN_NOISE_SIGMAS, NeighborObs, ObjectSpec, SensorReading
from sim_world.carried_view import CarriedObject, near, notice
from sim_world.links import Links, clear_segments
from sim_world.obstacles import Obstacles
from sim_world.scenario import Scenario

_TWO_PI = 2.0 * math.pi

Floats = npt.NDArray[np.float64]  # coordinates [m], angles [rad], distances [m]
Ints = npt.NDArray[np.int64]  # robot ids or indices
Bools = npt.NDArray[np.bool_]
Words = npt.NDArray[np.uint64]


def wrap_angle(a: npt.ArrayLike) -> Floats:
    """Wrap angles [rad] to [-pi, pi)."""
    w = np.mod(np.asarray(a, dtype=float) + math.pi, _TWO_PI) - math.pi
    # mod of a tiny negative number rounds up to 2*pi, which would give +pi
    return np.where(w >= math.pi, w - _TWO_PI, w)


@dataclass(frozen=True)
class _Snapshot:
    """Everything sense_all() derives from one version of the world."""

    version: int
    readings: dict[int, SensorReading]
    true_scans: dict[int, tuple[float, ...]]  # noise-free; empty without a scan


class World:
    """Poses, obstacles and doors; answers what each robot's sensors read, in its own frame."""

    def __init__(self, scenario: Scenario, *, epoch: int = 0) -> None:
        self.scenario = scenario
        self.scan = scenario.scan
        self.epoch = epoch  # seeds the scan's noise with the scenario's seed (the service's epoch)
        self.comm_range = scenario.comm_range  # [m]
        self.bounds = scenario.bounds  # xmin, ymin, xmax, ymax [m]
        self._static = [Polygon(p) for p in scenario.obstacles]
        self._door_poly = {d.name: Polygon(d.polygon) for d in scenario.doors}
        self._door_closed = {d.name: d.closed for d in scenario.doors}
        self._poses: dict[int, tuple[float, float, float]] = {
            i: (float(x), float(y), float(h)) for i, (x, y, h) in enumerate(scenario.robots)
        }
        self._next_id = len(scenario.robots)
        self.version = 0  # bumped on every change; caches compare against it
        self._obstacles: Obstacles | None = None  # rebuilt lazily after a door change
        self._carried: CarriedObject | None = None  # the object while a transport runs (carried_view.py)
        self._seen_obstacles: Obstacles | None = None  # O and the carried object: what robots sense
        self._snapshot: _Snapshot | None = None
        self._links: Links | None = None

    # --- state ------------------------------------------------------------------------------------------

    def robot_ids(self) -> list[int]:
        return sorted(self._poses)

    def pose(self, rid: int) -> tuple[float, float, float]:
        """Global pose x [m], y [m], heading [rad]."""
        try:
            return self._poses[rid]
        except KeyError:
            raise KeyError(f"no live robot with id {rid!r}") from None

    def poses(self) -> dict[int, tuple[float, float, float]]:
        return {rid: self._poses[rid] for rid in sorted(self._poses)}

    def add_robot(self, x: float, y: float, heading: float) -> int:
        """Place a new robot; its id continues after the largest id ever used (ids are never reused)."""
        values = (x, y, heading)
        if not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values
        ):
            raise ValueError(f"robot pose must be 3 finite numbers, got {values!r}")
        xmin, ymin, xmax, ymax = self.bounds
        if not (xmin < x < xmax and ymin < y < ymax):
            raise ValueError(f"robot at ({x:g}, {y:g}) is not strictly inside bounds {list(self.bounds)}")
        rid = self._next_id
        self._next_id += 1
        self._poses[rid] = (float(x), float(y), float(heading))
        self._changed()
        return rid

    def move_robot(self, rid: int, x: float, y: float, heading: float) -> None:
        """Put robot rid at a new pose (an actuator's goal reached: sim_world/local_actuator.py)."""
        self.pose(rid)
        xmin, ymin, xmax, ymax = self.bounds
        if not all(math.isfinite(v) for v in (x, y, heading)) or not (xmin < x < xmax and ymin < y < ymax):
            raise ValueError(f"robot {rid} cannot move to ({x:g}, {y:g}): not strictly inside the bounds")
        self._poses[rid] = (float(x), float(y), float(heading))
        self._changed()

    @property
    def carried(self) -> CarriedObject | None:
        return self._carried

    def set_carried(self, carried: CarriedObject | None) -> None:
        """The carried object's pose and coming sweep, or None once no transport runs: the robots'
        readings see it (carried_view.py); ground truth (obstacle_geometry) does not."""
        if carried != self._carried:
            self._carried = carried
            self._seen_obstacles = None
            self._changed()

    def set_object(self, obj: ObjectSpec) -> None:
        """The object measured anew: the mission's size from now on (sim_world/events.py ObjectChange).
        No reading changes with it; the version moves so that planners and the carry follow."""
        if obj != self.scenario.obj:
            self.scenario = replace(self.scenario, obj=obj)
            if self._carried is not None:
                self.set_carried(replace(self._carried, obj=obj))
            self._changed()

    def remove_robot(self, rid: int) -> None:
        if rid not in self._poses:
            raise KeyError(f"no live robot with id {rid!r}")
        del self._poses[rid]
        self._changed()

    def door_names(self) -> list[str]:
        return list(self._door_closed)

    def door_closed(self, name: str) -> bool:
        return self._door_closed[self._door(name)]

    def set_door(self, name: str, closed: bool) -> None:
        """Open or close a door; setting the state it already has is not a change."""
        self._door(name)
        if self._door_closed[name] != bool(closed):
            self._door_closed[name] = bool(closed)
            self._obstacles = self._seen_obstacles = None
            self._changed()

    def _door(self, name: str) -> str:
        if name not in self._door_closed:
            known = ", ".join(sorted(self._door_closed)) or "none"
            raise KeyError(f"no door named {name!r} (doors: {known})")
        return name

    def _changed(self) -> None:
        self.version += 1
        self._snapshot = None

    # --- geometry ---------------------------------------------------------------------------------------

    def _obs(self) -> Obstacles:
        if self._obstacles is None:
            closed = [self._door_poly[n] for n, c in self._door_closed.items() if c]
            self._obstacles = Obstacles(self._static + closed)
        return self._obstacles

    def _seen(self) -> Obstacles:
        if self._carried is None:
            return self._obs()
        if self._seen_obstacles is None:
            closed = [self._door_poly[n] for n, c in self._door_closed.items() if c]
            self._seen_obstacles = Obstacles([*self._static, *closed, self._carried.footprint()])
        return self._seen_obstacles

    def obstacle_geometry(self) -> BaseGeometry:
        """Shapely geometry of O: obstacles plus closed doors (the outer walls are not included)."""
        return self._obs().union

    def _nearest(self, xy: Floats, obs: Obstacles | None = None) -> tuple[Floats, Floats]:
        """d_min [m] and the nearest point of O (as the robots sense it, unless `obs`) or the walls, for
        points strictly inside the bounds."""
        xmin, ymin, xmax, ymax = self.bounds
        x, y = xy[:, 0], xy[:, 1]
        # distance to each wall, in the tie-break order left, right, bottom, top
        walls = np.stack([x - xmin, xmax - x, y - ymin, ymax - y], axis=1)
        k = np.argmin(walls, axis=1)
        d_wall = walls[np.arange(len(xy)), k]
        p_wall = np.stack(
            [np.choose(k, [np.full_like(x, xmin), np.full_like(x, xmax), x, x]),
             np.choose(k, [y, y, np.full_like(y, ymin), np.full_like(y, ymax)])],
            axis=1,
        )  # fmt: skip
        d_obs, p_obs = (obs or self._seen()).nearest(xy)
        use_obs = d_obs <= d_wall
        d = np.where(use_obs, d_obs, d_wall)
        p = np.where(use_obs[:, None], p_obs, p_wall)
        return d, p

    # --- sensing ----------------------------------------------------------------------------------------

    def sense_all(self) -> dict[int, SensorReading]:
        """Every live robot's reading, in its own frame. Cached until the world changes."""
        return dict(self._snap().readings)

    def sense(self, rid: int) -> SensorReading:
        self.pose(rid)  # KeyError for an unknown id
        if self._snapshot is not None:
            return self._snapshot.readings[rid]
        return self._sense_one(rid)

    def neighbors(self) -> dict[int, tuple[int, ...]]:
        """Global line-of-sight adjacency, sorted ids; the same rule as sense(). From the links alone."""
        return dict(self.links().adjacency)

    def nearest_obstacle(self, rid: int) -> tuple[float, tuple[float, float]]:
        """(d_min [m], nearest obstacle or wall point, global x, y [m]). From the links alone."""
        self.pose(rid)
        return self.links().nearest[rid]

    def true_scans(self) -> dict[int, tuple[float, ...]]:
        """Every live robot's range scan without noise (empty without a scan): ground truth, for the
        reference planner; the readings carry the noisy one."""
        return dict(self._snap().true_scans)

    def sensed_scans(self) -> dict[int, tuple[float, ...]]:
        """Every live robot's range scan as its reading carries it, noise included (empty without a
        scan): what the robots plan from."""
        return {i: r.scan for i, r in self._snap().readings.items() if r.scan is not None}

    def set_epoch(self, epoch: int) -> None:
        """Take another world service start's epoch: the scans' noise is drawn anew (as the service
        drew it), nothing else changes."""
        if epoch != self.epoch:
            self.epoch = epoch
            self._snapshot = None

    def _scans(
        self, ids: Ints, poses: Floats, d_min: Floats, obs: Obstacles | None = None
    ) -> tuple[Floats, Floats]:
        """The true and the noisy scans (rows of B beams [m]) of robots `ids` at `poses`, whose d_min
        is given; the rules are the module's."""
        assert self.scan is not None
        spec = self.scan
        angle = poses[:, 2:3] + _TWO_PI * np.arange(spec.beams) / spec.beams  # [rad] global
        hits = self._cast(poses[:, :2], angle, spec.max_range, obs)
        true = np.where(d_min[:, None] == 0.0, 0.0, np.minimum(hits, spec.max_range))
        if spec.noise == 0.0:
            return true, true
        g = np.clip(_gaussian(spec.seed, self.epoch, ids, spec.beams), -SCAN_NOISE_SIGMAS, SCAN_NOISE_SIGMAS)
        noisy = np.where(true < spec.max_range, np.clip(true + spec.noise * g, 0.0, spec.max_range), true)
        return true, noisy

    def cast(self, bearings: Floats) -> Floats:
        """Per live robot (rows, ascending ids), the distance [m] along each bearing of its row (own frame
        [rad]) to the first obstacle, closed door or wall point: beams of any layout (ros_topics.py)."""
        _ids, poses = self._arrays()
        xmin, ymin, xmax, ymax = self.bounds
        return self._cast(poses[:, :2], poses[:, 2:3] + bearings, 2.0 * math.hypot(xmax - xmin, ymax - ymin))

    def _cast(self, xy: Floats, angle: Floats, reach: float, obs: Obstacles | None = None) -> Floats:
        """Distances [m] from each robot's xy along its row of global angles, to O or the walls; the
        obstacles are tried within `reach` only."""
        cos, sin = np.cos(angle), np.sin(angle)
        xmin, ymin, xmax, ymax = self.bounds
        x, y = xy[:, 0:1], xy[:, 1:2]
        with np.errstate(divide="ignore"):  # a ray parallel to a wall never meets it: inf
            # robots are strictly inside the bounds: the wall ahead gives the positive quotient
            walls = np.minimum(
                np.maximum((xmax - x) / cos, (xmin - x) / cos), np.maximum((ymax - y) / sin, (ymin - y) / sin)
            )
        return np.minimum((obs or self._seen()).ray_hits(xy, cos, sin, reach), walls)

    def _arrays(self) -> tuple[Ints, Floats]:
        ids = np.array(sorted(self._poses), dtype=np.int64)
        poses = np.array([self._poses[i] for i in ids.tolist()], dtype=float).reshape(-1, 3)
        return ids, poses

    def _snap(self) -> _Snapshot:
        if self._snapshot is None or self._snapshot.version != self.version:
            self._snapshot = self._compute_all()
        return self._snapshot

    def links(self) -> Links:
        """The world's links and nearest obstacles as columns (the rules of sense()). Cached until the
        world changes."""
        if self._links is None or self._links.version != self.version:
            self._links = self._compute_links()
        return self._links

    def _compute_links(self) -> Links:
        ids, poses = self._arrays()
        xy = poses[:, :2]
        r = self.comm_range
        if len(ids) >= 2:
            # query a hair wider, then apply the exact hypot(dx, dy) <= r rule below
            pairs = cKDTree(xy).query_pairs(r * (1 + 1e-9) + 1e-12, output_type="ndarray")
        else:
            pairs = np.empty((0, 2), dtype=np.int64)
        a, b = pairs[:, 0], pairs[:, 1]
        swap = a > b  # keep lo -> hi so every segment is built the same way (index order = id order)
        a, b = np.where(swap, b, a), np.where(swap, a, b)
        length = np.hypot(xy[b, 0] - xy[a, 0], xy[b, 1] - xy[a, 1])
        keep = length <= r
        a, b = a[keep], b[keep]
        d_min, p_near = self._nearest(xy)
        clear = clear_segments(self._seen().blocked, xy, a, b, d_min, length[keep])
        a, b = a[clear], b[clear]
        # both directions of every link, sorted by observer then neighbour
        src = np.concatenate([a, b])
        dst = np.concatenate([b, a])
        src, dst = self._nearest_few(poses, src, dst)
        order = np.argsort(src * len(ids) + dst, kind="stable")  # lexsort((dst, src)), in one key
        return Links(self.version, ids, poses, src[order], dst[order], d_min, p_near)

    def _compute_all(self) -> _Snapshot:
        links = self.links()
        ids, poses, src, dst, d_min, p_near = (
            links.ids, links.poses, links.src, links.dst, links.d_min, links.p_near
        )  # fmt: skip
        rng, bearing, rel = _relative(poses[src], poses[dst])
        ob_bearing = _obstacle_bearing(poses, d_min, p_near)

        id_list = ids.tolist()
        dst_ids = ids[dst].tolist()
        rng_l, bearing_l, rel_l = rng.tolist(), bearing.tolist(), rel.tolist()
        bounds = np.searchsorted(src, np.arange(len(ids) + 1)).tolist()
        readings: dict[int, SensorReading] = {}
        d_l, ob_l = d_min.tolist(), ob_bearing.tolist()
        # one pass builds every observation (fields in NeighborObs order); each robot takes its slice
        every = list(map(NeighborObs, dst_ids, rng_l, bearing_l, rel_l))
        for k, rid in enumerate(id_list):
            lo, hi = bounds[k], bounds[k + 1]
            obs = tuple(every[lo:hi])
            readings[rid] = SensorReading(neighbors=obs, obstacle_range=d_l[k], obstacle_bearing=ob_l[k])
        true_scans: dict[int, tuple[float, ...]] = {}
        if self.scan is not None and len(ids):
            true, noisy = self._scans(ids, poses, d_min)
            true_scans = dict(zip(id_list, map(tuple, true.tolist()), strict=True))
            scans = (
                true_scans if noisy is true else dict(zip(id_list, map(tuple, noisy.tolist()), strict=True))
            )
            for rid in id_list:
                readings[rid] = self._with_scan(readings[rid], scans[rid])
        if self._carried is not None:
            self._tell_carried(ids, poses, readings)
        return _Snapshot(version=self.version, readings=readings, true_scans=true_scans)

    def _tell_carried(self, ids: Ints, poses: Floats, readings: dict[int, SensorReading]) -> None:
        """Give the robots near the carried object its notice (carried_view.py), in their frames."""
        carried = self._carried
        assert carried is not None
        k = np.flatnonzero(near(carried, poses[:, :2], self.comm_range))
        if not len(k):
            return
        d, p = self._nearest(poses[k, :2], self._obs())
        bearing = _obstacle_bearing(poses[k], d, p)
        clear_scans: list[tuple[float, ...]] = [()] * len(k)
        if self.scan is not None:
            _true, noisy = self._scans(ids[k], poses[k], d, self._obs())
            clear_scans = list(map(tuple, noisy.tolist()))
        for j, i in enumerate(k.tolist()):
            rid = int(ids[i])
            r = readings[rid]
            told = notice(carried, self._poses[rid], (float(d[j]), float(bearing[j])), r.scan, clear_scans[j])
            readings[rid] = replace(r, carried=told)

    def _nearest_few(self, poses: Floats, src: Ints, dst: Ints) -> tuple[Ints, Ints]:
        """The links (both directions, src observes dst) kept under max_neighbours: u and v are
        neighbours when each is among the other's max_neighbours nearest (ties to the lower index, the
        lower id). Every robot then senses at most that many, and links stay two-way, as the paper's
        undirected graph has them (reading note 10)."""
        limit = self.scenario.max_neighbours
        if limit is None or not len(src):
            return src, dst
        dist = np.hypot(poses[dst, 0] - poses[src, 0], poses[dst, 1] - poses[src, 1])
        order = np.lexsort((dst, dist, src))
        src, dst = src[order], dst[order]
        first = np.searchsorted(src, src)  # where each observer's run starts
        near = np.arange(len(src)) - first < limit
        span = int(max(src.max(), dst.max())) + 1
        keep = near & np.isin(dst * span + src, src[near] * span + dst[near])  # and the other way too
        return src[keep], dst[keep]

    def _with_scan(self, reading: SensorReading, scan: tuple[float, ...]) -> SensorReading:
        assert self.scan is not None
        return SensorReading(
            reading.neighbors,
            reading.obstacle_range,
            reading.obstacle_bearing,
            scan=scan,
            scan_range=self.scan.max_range,
            scan_noise=self.scan.noise,
        )

    def _sense_one(self, rid: int) -> SensorReading:
        """One robot's reading without building the whole snapshot (same arithmetic as _compute_all,
        the carried object's notice included: a carrier asks a few robots a round). Under
        max_neighbours a link depends on the neighbour's nearest too: the snapshot's reading."""
        if self.scenario.max_neighbours is not None:
            return self._snap().readings[rid]
        ids, poses = self._arrays()
        k = int(np.searchsorted(ids, rid))
        xy = poses[:, :2]
        others = np.flatnonzero(ids != rid)
        lo = np.minimum(others, k)
        hi = np.maximum(others, k)
        near = np.hypot(xy[hi, 0] - xy[lo, 0], xy[hi, 1] - xy[lo, 1]) <= self.comm_range
        lo, hi, others = lo[near], hi[near], others[near]
        clear = ~self._seen().blocked(xy[lo], xy[hi])
        dst = others[clear]
        src = np.full(len(dst), k)
        rng, bearing, rel = _relative(poses[src], poses[dst])
        d_min, p_near = self._nearest(xy[k : k + 1])
        ob_bearing = _obstacle_bearing(poses[k : k + 1], d_min, p_near)
        obs = tuple(
            NeighborObs(id=j, range=r_, bearing=b_, rel_heading=h_)
            for j, r_, b_, h_ in zip(ids[dst].tolist(), rng.tolist(), bearing.tolist(), rel.tolist())
        )
        reading = SensorReading(
            neighbors=obs, obstacle_range=float(d_min[0]), obstacle_bearing=float(ob_bearing[0])
        )
        if self.scan is not None:
            _true, noisy = self._scans(ids[k : k + 1], poses[k : k + 1], d_min)
            reading = self._with_scan(reading, tuple(noisy[0].tolist()))
        if self._carried is None:
            return reading
        readings = {rid: reading}
        self._tell_carried(ids[k : k + 1], poses[k : k + 1], readings)
        return readings[rid]


def _relative(obs: Floats, nb: Floats) -> tuple[Floats, Floats, Floats]:
    """Range [m], bearing [rad] and relative heading [rad] of poses nb as seen from poses obs (rows)."""
    dx = nb[:, 0] - obs[:, 0]
    dy = nb[:, 1] - obs[:, 1]
    return (
        np.hypot(dx, dy),
        wrap_angle(np.arctan2(dy, dx) - obs[:, 2]),
        wrap_angle(nb[:, 2] - obs[:, 2]),
    )


def _obstacle_bearing(poses: Floats, d_min: Floats, p_near: Floats) -> Floats:
    """Bearing [rad] of the nearest obstacle point in each robot's frame; 0.0 when the robot is on O."""
    bearing = wrap_angle(np.arctan2(p_near[:, 1] - poses[:, 1], p_near[:, 0] - poses[:, 0]) - poses[:, 2])
    return np.where(d_min == 0.0, 0.0, bearing)


def _mix(x: Words) -> Words:
    """splitmix64's finaliser: a 64-bit word hashed into a well-spread one (arithmetic mod 2**64)."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _gaussian(seed: int, epoch: int, ids: Ints, beams: int) -> Floats:
    """Standard Gaussians, one per (robot, beam): a pure function of (seed, epoch, id, beam), so a
    robot's noise does not depend on which other robots are sensed with it, nor on any order."""
    key = _mix(_mix(np.array([seed], dtype=np.uint64)) ^ np.uint64(epoch))
    per_robot = _mix(key ^ ids.astype(np.uint64))
    words = _mix(per_robot[:, None] ^ np.arange(2 * beams, dtype=np.uint64))
    u = ((words >> np.uint64(11)).astype(float) + 0.5) * 2.0**-53  # uniform in (0, 1)
    return np.sqrt(-2.0 * np.log(u[:, 0::2])) * np.cos(_TWO_PI * u[:, 1::2])
