"""One robot's place in the swept model (agent/core/swept/moves.py tells the model): the carried box
inflated by the scan's margin, the scan's points in the robot's own frame, the headings they block and
the free gaps between them, whether a rotation, a translation or a screw of the box is clear, and the
robot's BINS headings, its class and theta_d."""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.core.classify import theta_d as paper_theta_d
from agent.core.geometry import delta, mod_pi
from agent.core.types import SCAN_NOISE_SIGMAS, NeighborObs, ObjectSpec, SafetyClass, SensorReading

BINS = 12  # H: heading bins over [0, pi)


# The swept message's beams are uint16 counts of BEAM_STEP: a millimetre, up to 65.535 m.
BEAM_STEP = 1e-3  # [m]
MAX_BEAM_STEPS = (1 << 16) - 1
_STEP_METRES = (np.arange(MAX_BEAM_STEPS + 1, dtype=np.float64) * BEAM_STEP).astype(np.float32)


BIN_WIDTH = math.pi / BINS  # [rad]


# The uniform bins k * pi / BINS [rad, own frame]: a place's headings (Place.headings) start from them.
HEADINGS = tuple(k * BIN_WIDTH for k in range(BINS))


Point = tuple[float, float]  # [m] in one robot's own frame


Interval = tuple[float, float]  # [rad] a closed arc of headings lo <= hi within [0, pi]


# What a robot without a scan takes as its points: one on itself blocks every heading, so it holds
# none and no move passes through it; knowing nothing of its surroundings, it cannot vouch for any.
BLIND: tuple[Point, ...] = ((0.0, 0.0),)


def scan_resolution(beams: int, max_range: float, obj: ObjectSpec) -> float:
    """[m] r: the scan's resolution, how close the box may come unseen to what the beams missed.

    A point of a move lies within RHO = comm_range / 2 + MaxDim / 2 of a robot that sees it
    (sim_world/resolution.py), and a convex corner of 90 degrees or more that pokes in between two
    beams there, or a wall they graze, can meet the box no closer than the gap the beams leave at that
    range, 2 RHO sin(pi / B). With the default range R = comm_range + MaxDim / 2, 2 RHO is
    R + MaxDim / 2. The world refuses a scenario whose obstacles a robot's scan does not resolve to
    this (a sharper tip, a thinner wall seen end-on): the module above checks it on ground truth."""
    return (max_range + obj.max_dim / 2.0) * math.sin(math.pi / beams) if beams else 0.0


def scan_margin(beams: int, max_range: float, noise: float, obj: ObjectSpec) -> float:
    """[m] how far the box is inflated on every side: the scan's resolution, 3 sigma, where the
    world truncates a beam's noise, and the half millimetre by which wire_scan may move a point."""
    return scan_resolution(beams, max_range, obj) + SCAN_NOISE_SIGMAS * noise + BEAM_STEP / 2.0


def reading_box(reading: SensorReading, obj: ObjectSpec) -> Box:
    """The object inflated by the margin of this reading's scan: the box a robot plans with."""
    return Box.inflated(obj, scan_margin(len(reading.scan), reading.scan_range, reading.scan_noise, obj))


def neighbour_pose(nb: NeighborObs) -> tuple[float, float, float]:
    """A neighbour's position (dx, dy) [m] and heading phi [rad] in our frame, from our reading of it."""
    return nb.range * math.cos(nb.bearing), nb.range * math.sin(nb.bearing), nb.rel_heading


@dataclass(frozen=True)
class Box:
    """The object's footprint as every test sees it: half extents [m] after the margin."""

    a: float  # along the object's long axis
    b: float  # across it

    @classmethod
    def inflated(cls, obj: ObjectSpec, margin: float) -> Box:
        return cls(obj.length / 2.0 + margin, obj.width / 2.0 + margin)


def scan_steps(scan: Sequence[float] | npt.NDArray[np.float32]) -> npt.NDArray[np.uint16]:
    """The beams in whole BEAM_STEPs, as the swept message carries them: each rounded to the nearest
    millimetre, a negative one (or NaN: nothing known, so blocked) to 0, one past MAX_BEAM_STEPS
    (inf too) to it, which is then a beam that saw nothing (scan_points)."""
    mm = np.rint(np.asarray(scan, np.float64) / BEAM_STEP)
    mm[np.isnan(mm)] = 0.0  # (and the clip takes inf and -inf to the ends)
    out: npt.NDArray[np.uint16] = np.clip(mm, 0, MAX_BEAM_STEPS).astype(np.uint16)
    return out


def step_scans(steps: npt.NDArray[np.uint16]) -> npt.NDArray[np.float32]:
    """[m] the beams of scan_steps, as the batch core's scan columns hold them: each a float32."""
    out: npt.NDArray[np.float32] = _STEP_METRES[steps]
    return out


def step_beams(steps: npt.NDArray[np.uint16]) -> tuple[float, ...]:
    """[m] the beams of scan_steps, as a message holds them (step_scans' float32, as floats)."""
    out: list[float] = step_scans(steps).tolist()
    return tuple(out)


def wire_scan(scan: Sequence[float]) -> tuple[float, ...]:
    """The beams [m] as the swept message carries them (scan_steps, step_beams). A robot plans its own
    place from these too, and so does the reference, so that a sender, its receivers and the reference
    all see the very same numbers; wire_scan(wire_scan(s)) == wire_scan(s)."""
    return step_beams(scan_steps(scan))


def wire_scans(scans: Sequence[Sequence[float]]) -> list[tuple[float, ...]]:
    """wire_scan of each scan, as one array where they have as many beams (it is elementwise)."""
    if len({len(s) for s in scans}) != 1:
        return [wire_scan(s) for s in scans]
    rows: list[list[float]] = step_scans(scan_steps(np.array(scans, np.float64))).tolist()
    return [tuple(row) for row in rows]


def scan_points(scan: Sequence[float], max_range: float) -> tuple[Point, ...]:
    """The obstacle points of one scan in the scanning robot's frame: every beam that hit something
    (beam k looks along 2*pi*k/len(scan), a beam of max_range saw nothing, also once rounded by
    wire_scan); BLIND without a scan."""
    if not scan:
        return BLIND
    limit = _nothing_from(max_range)
    return tuple((r * c, r * s) for r, (c, s) in zip(scan, _beam_axes(len(scan)), strict=True) if r < limit)


@functools.lru_cache(maxsize=16)
def _beam_axes(n: int) -> tuple[tuple[float, float], ...]:
    """(cos, sin) of each of n beams' directions: every robot of a swarm scans alike."""
    step = 2.0 * math.pi / n
    return tuple((math.cos(k * step), math.sin(k * step)) for k in range(n))


@functools.lru_cache(maxsize=16)
def _nothing_from(max_range: float) -> float:
    """[m] the beams this long or longer saw nothing: the scan's range, also once wire_scan rounds it."""
    return min(max_range, wire_scan((max_range,))[0])


def moved_points(points: Sequence[Point], dx: float, dy: float, phi: float) -> tuple[Point, ...]:
    """Points of a robot at (dx, dy) whose heading is phi relative to ours, turned into our frame."""
    c, s = math.cos(phi), math.sin(phi)
    return tuple((dx + c * x - s * y, dy + s * x + c * y) for x, y in points)


def _arcs(lo: float, hi: float) -> list[Interval]:
    """The heading arc [lo, hi] (hi - lo <= pi) as closed intervals within [0, pi]."""
    start = mod_pi(lo)
    end = start + (hi - lo)
    if end < math.pi:
        return [(start, end)]
    # it crosses pi = 0: both ends of the range hold it, so the wrap point is blocked from either side
    return [(start, math.pi), (0.0, end - math.pi)]


def point_blocks(x: float, y: float, box: Box) -> list[Interval]:
    """The headings [rad, within [0, pi]] at which the box centred on the origin holds point (x, y)."""
    r = math.hypot(x, y)
    if r > math.hypot(box.a, box.b):
        return []
    if r <= box.b:
        return [(0.0, math.pi)]
    beta = math.atan2(y, x)
    # With psi = beta - theta (mod pi, in [-pi/2, pi/2]): |sin psi| <= b/r and |cos psi| <= a/r.
    s = math.asin(box.b / r)
    c = math.acos(box.a / r) if r > box.a else 0.0
    if c > s:  # float noise at the corner radius
        return []
    if c == 0.0:
        return _arcs(beta - s, beta + s)
    return _arcs(beta - s, beta - c) + _arcs(beta + c, beta + s)


def blocked_headings(points: Sequence[Point], box: Box) -> tuple[Interval, ...]:
    """The union of every point's blocked headings, as sorted disjoint closed intervals in [0, pi]."""
    return merge_arcs(arc for x, y in points for arc in point_blocks(x, y, box))


def merge_arcs(arcs: Iterable[Interval]) -> tuple[Interval, ...]:
    """The union of closed heading intervals, as sorted disjoint ones."""
    merged: list[Interval] = []
    for lo, hi in sorted(arcs):
        if merged and lo <= merged[-1][1]:
            if hi > merged[-1][1]:
                merged[-1] = (merged[-1][0], hi)
        else:
            merged.append((lo, hi))
    return tuple(merged)


Gaps = tuple[Interval, ...] | None  # the free headings between blocked ones; None: all are free


Where = tuple[int, float] | None  # (which gap, the heading unrolled into it); None: a blocked heading


def free_gaps(blocked: Sequence[Interval]) -> Gaps:
    """The open arcs of headings between the blocked intervals, unrolled: the last one, across pi = 0,
    runs past pi. Two headings can be turned between in place iff they lie in the same gap."""
    if not blocked:
        return None
    gaps = [(hi, lo) for (_, hi), (lo, _) in itertools.pairwise(blocked)]
    gaps.append((blocked[-1][1], blocked[0][0] + math.pi))
    return tuple((lo, hi) for lo, hi in gaps if lo < hi)


def locate(gaps: Gaps, theta: float) -> Where:
    """Which free gap heading theta [rad, any] lies in, and theta unrolled into it."""
    t = mod_pi(theta)
    if gaps is None:
        return (0, t)
    for k, (lo, hi) in enumerate(gaps):
        if lo < t < hi:
            return (k, t)
        if lo < t + math.pi < hi:
            return (k, t + math.pi)
    return None


def fits(blocked: Sequence[Interval], theta: float) -> bool:
    """True if heading theta [rad, any] is blocked by none of the intervals."""
    return locate(free_gaps(blocked), theta) is not None


def turn_between(gaps: Gaps, start: Where, end: Where) -> float | None:
    """The signed turn [rad] (counter-clockwise positive) in place from one located heading to
    another, None if no free arc joins them. Inside a gap the arc within it is the only free one;
    where nothing is blocked both are, and the shorter is taken (counter-clockwise on a tie)."""
    if start is None or end is None or start[0] != end[0]:
        return None
    turn = end[1] - start[1]
    if gaps is None:
        turn = mod_pi(turn)
        return turn if turn <= math.pi - turn else turn - math.pi
    return turn


def rotation(blocked: Sequence[Interval], start: float, end: float) -> float | None:
    """The signed turn [rad] of the shorter free arc from heading start to heading end, in place; None
    if both arcs are blocked. Headings repeat after pi."""
    gaps = free_gaps(blocked)
    return turn_between(gaps, locate(gaps, start), locate(gaps, end))


def sweeps_clear(
    points: npt.ArrayLike, box: Box, thetas: Sequence[float], dx: float, dy: float
) -> list[bool]:
    """For each heading theta: True if the box at theta, translated from the origin to (dx, dy),
    touches none of the points (rows x, y). Point q is inside the swept hexagon iff some t in [0, 1]
    puts q - t*(dx, dy) inside the box: on each of the box's axes the t that do form an interval (all
    of them, or none, where the segment runs across that axis), and q is inside iff these meet in [0, 1]."""
    q = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(q) == 0:
        return [True] * len(thetas)
    c = np.array([math.cos(t) for t in thetas])[:, None]
    s = np.array([math.sin(t) for t in thetas])[:, None]
    x, y = q[:, 0], q[:, 1]
    lo, hi = np.zeros((len(thetas), len(q))), np.ones((len(thetas), len(q)))
    inside = np.ones((len(thetas), len(q)), dtype=bool)
    # the points and the segment in each box's frame, axis by axis
    for qq, e, half in ((c * x + s * y, c * dx + s * dy, box.a), (-s * x + c * y, -s * dx + c * dy, box.b)):
        moving = e != 0.0
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # a subnormal e: t at +-inf
            t1, t2 = (qq - half) / e, (qq + half) / e
        lo = np.where(moving, np.maximum(lo, np.minimum(t1, t2)), lo)
        hi = np.where(moving, np.minimum(hi, np.maximum(t1, t2)), hi)
        inside &= moving | (np.abs(qq) <= half)
    clear: list[bool] = np.logical_not(np.any(inside & (lo <= hi), axis=1)).tolist()
    return clear


def sweep_clear(points: Sequence[Point], box: Box, theta: float, dx: float, dy: float) -> bool:
    """True if the box at heading theta, translated from the origin to (dx, dy), touches none of the
    points (sweeps_clear for one heading)."""
    return sweeps_clear(points, box, (theta,), dx, dy)[0]


# [m] how far a point may move relative to the turning box between two of screw_clear's samples
SCREW_STEP = 0.005


def screw_clear(points: npt.ArrayLike, box: Box, theta: float, turn: float, dx: float, dy: float) -> bool:
    """True if the box, its centre going from the origin to (dx, dy) while its heading turns linearly
    from theta by turn [rad], touches none of the points. Checked at samples so close that no point
    moves more than SCREW_STEP relative to the box between two, against the box grown by that much:
    a point inside the box between two samples is inside the grown box at the nearer one, so the test
    errs only on the safe side."""
    q = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(q) == 0:
        return True
    # |q - s*(dx, dy)| is convex in s: its largest value is at one end
    farthest = float(np.max(np.maximum(np.hypot(q[:, 0], q[:, 1]), np.hypot(q[:, 0] - dx, q[:, 1] - dy))))
    speed = math.hypot(dx, dy) + abs(turn) * farthest  # [m] per unit s, for any point in the box frame
    n = max(1, math.ceil(speed / (2.0 * SCREW_STEP)))
    grow = speed / (2.0 * n)  # <= SCREW_STEP: a point is within this of where it is at the nearest sample
    s = np.linspace(0.0, 1.0, n + 1)
    # every 16th sample first: most screws that fail, fail there, and a touch at any sample is one
    for part in (s[::16], s[np.arange(n + 1) % 16 != 0]):
        k = part[:, None]
        th = theta + turn * k
        c, sn = np.cos(th), np.sin(th)
        px, py = q[:, 0] - k * dx, q[:, 1] - k * dy
        if np.any((np.abs(c * px + sn * py) <= box.a + grow) & (np.abs(-sn * px + c * py) <= box.b + grow)):
            return False
    return True


@dataclass(frozen=True)
class Place:
    """What one robot's scan says about the object centred on that robot, in the robot's frame."""

    points: tuple[Point, ...]
    blocked: tuple[Interval, ...]
    gaps: Gaps
    headings: tuple[float, ...]  # [rad] in [0, pi), own frame: bin k's heading (heading_bins)
    fitting: tuple[int, ...]  # the heading bins at which the box fits
    bins: tuple[Where, ...]  # each bin located among the gaps

    @property
    def turns_freely(self) -> bool:
        """No heading blocked: the object can turn all round here."""
        return not self.blocked


def heading_bins(gaps: Gaps) -> tuple[float, ...]:
    """The headings [rad, own frame, in [0, pi)] of a place's BINS bins: the uniform ones, except that
    every free gap holding none of them gets one, the nearest bin that lies in no gap (blocked anyway)
    moved to the gap's middle, gaps taken in order, ties to the lower bin. Only gaps narrower than
    the bin spacing can hold no uniform bin, and without this a robot between two walls that leave the
    box a few degrees of play would hold no heading at all. A function of the free gaps alone, so that
    a neighbour computes the same from the same beams."""
    if not gaps:
        return HEADINGS
    headings = list(HEADINGS)
    spare = [k for k, h in enumerate(HEADINGS) if locate(gaps, h) is None]
    for lo, hi in gaps:
        if spare and not any(locate(((lo, hi),), h) is not None for h in HEADINGS):
            middle = mod_pi((lo + hi) / 2.0)
            k = min(spare, key=lambda j: (delta(HEADINGS[j], middle), j))
            spare.remove(k)
            headings[k] = middle
    return tuple(headings)


def place(points: tuple[Point, ...], box: Box) -> Place:
    blocked = blocked_headings(points, box)
    gaps = free_gaps(blocked)
    headings = heading_bins(gaps)
    bins = tuple(locate(gaps, h) for h in headings)
    return Place(points, blocked, gaps, headings, tuple(k for k in range(BINS) if bins[k] is not None), bins)


def swept_class(p: Place) -> SafetyClass:
    """U if no heading fits, S if the object turns all round, SM otherwise."""
    if not p.fitting:
        return SafetyClass.U
    return SafetyClass.S if p.turns_freely else SafetyClass.SM


def swept_theta_d(p: Place, obstacle_bearing: float) -> float | None:
    """For an SM place: the fitting bin's heading [rad] nearest the paper's theta_d (along the nearest
    wall), so a display shows the heading the plan can hold nearest the paper's; None elsewhere."""
    if swept_class(p) is not SafetyClass.SM:
        return None
    wall = paper_theta_d(obstacle_bearing)
    return min((p.headings[k] for k in p.fitting), key=lambda h: (delta(h, wall), h))
