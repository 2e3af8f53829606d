"""The carried object's record, as the world service keeps and journals it (world/admin/object,
docs/protocol.md): {"op": "object", "round", "pose": [x, y, theta], "status", "reason"?, "sweep"?,
"rounds"?}: the sweep the poses it will take within the next `rounds` rounds (global frame), which the
world puts into the readings of the robots near it (docs/transport.md, "Robots make way")."""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from typing import Any

from sim_world.transport.stepper import Status
from sim_world.world_ops import OpError

STATUSES = tuple(s.value for s in Status)
MAX_REASON = 500  # [characters]
MAX_SWEEP = 4096  # poses of a sweep
MAX_ROUNDS = 1000  # rounds a sweep looks ahead


def _sweep(sweep: Any, rounds: Any) -> dict[str, Any]:
    if isinstance(rounds, bool) or not isinstance(rounds, int) or not 0 <= rounds <= MAX_ROUNDS:
        raise OpError(f"object: field 'rounds' must be an integer in 0..{MAX_ROUNDS}, got {rounds!r}")
    if not isinstance(sweep, list) or len(sweep) > MAX_SWEEP or not all(_is_pose(p) for p in sweep):
        raise OpError(f"object: field 'sweep' must be a list of at most {MAX_SWEEP} poses [x, y, theta]")
    return {"sweep": [[float(v) for v in p] for p in sweep], "rounds": rounds}


def _is_pose(p: Any) -> bool:
    return (
        isinstance(p, list)
        and len(p) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in p)
    )


def object_record(args: dict[str, Any]) -> dict[str, Any]:
    """The admin arguments as the record kept; OpError (one line) for anything malformed."""
    rnd, pose, status = args.get("round"), args.get("pose"), args.get("status")
    if isinstance(rnd, bool) or not isinstance(rnd, int) or rnd < 0:
        raise OpError(f"object: field 'round' must be an integer >= 0, got {rnd!r}")
    if (
        not isinstance(pose, list)
        or len(pose) != 3
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pose)
    ):
        raise OpError(f"object: field 'pose' must be 3 finite numbers [x, y, theta], got {pose!r}")
    if status not in STATUSES:
        raise OpError(f"object: field 'status' must be one of {', '.join(STATUSES)}, got {status!r}")
    reason = args.get("reason")
    if reason is not None and (not isinstance(reason, str) or len(reason) > MAX_REASON):
        raise OpError(f"object: field 'reason' must be a string of at most {MAX_REASON} characters")
    out = {"op": "object", "round": rnd, "pose": [float(v) for v in pose], "status": status}
    if "sweep" in args or "rounds" in args:
        out |= _sweep(args.get("sweep"), args.get("rounds"))
    return out | ({"reason": reason} if reason else {})


def record_at(carried: Mapping[str, Any], rnd: int) -> dict[str, Any] | None:
    """The object's record at round rnd, from result.json's `carried` block (its poses after each round
    and its changes of status); None before it set off, or where nothing was carried."""
    poses, changes = carried.get("poses", []), carried.get("changes", [])
    k = bisect.bisect_right(poses, rnd, key=lambda p: p[0])
    if not k:
        return None
    r, x, y, theta = poses[k - 1]
    j = bisect.bisect_right(changes, rnd, key=lambda c: c["round"])
    said = changes[j - 1] if j else {"status": "moving"}
    out = {"op": "object", "round": r, "pose": [x, y, theta], "status": said["status"]}
    return out | ({"reason": said["reason"]} if said.get("reason") else {})
