"""O as the world's geometry queries see it: its parts in STRtrees, for line of sight, the nearest point
and the range scan's rays (sim_world/world.py states the rules)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon

Floats = npt.NDArray[np.float64]
Bools = npt.NDArray[np.bool_]

_RAY_CELLS = 1 << 18  # (robot, edge, beam) triples per block of the ray cast: a few MB of temporaries
# A ray that meets an edge's line this little past one of its ends (a fraction of the edge) hits the
# edge: no ray slips through the vertex two edges share between their two rounded solutions.
_ON_EDGE = 1e-9


class Obstacles:
    """O for one door state: its parts in an STRtree (for LOS and nearest-point queries)."""

    def __init__(self, parts: list[Polygon]) -> None:
        self.parts = np.array(parts, dtype=object)
        self.tree = shapely.STRtree(self.parts) if parts else None
        self.union = shapely.union_all(self.parts) if parts else shapely.GeometryCollection()
        rings = [np.asarray(p.exterior.coords, dtype=float) for p in parts]
        # every boundary edge of every part, as x0, y0, x1, y1 [m]
        self.edges = (
            np.concatenate([np.hstack([r[:-1], r[1:]]) for r in rings]) if rings else np.empty((0, 4))
        )
        self.edge_tree = shapely.STRtree(shapely.linestrings(self.edges.reshape(-1, 2, 2))) if rings else None

    def blocked(self, a: Floats, b: Floats) -> Bools:
        """For segments a[k]-b[k] (arrays (m, 2) [m]), whether each intersects O."""
        out = np.zeros(len(a), dtype=bool)
        if self.tree is None or len(a) == 0:
            return out
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        hit, _ = self.tree.query(lines, predicate="intersects")
        out[hit] = True
        return out

    def nearest(self, xy: Floats) -> tuple[Floats, Floats]:
        """Distance [m] from each point to O and the nearest point of O; inf where O is empty."""
        n = len(xy)
        dist = np.full(n, np.inf)
        pts = np.array(xy, dtype=float)
        if self.tree is None or n == 0:
            return dist, pts
        points = shapely.points(xy)
        (src, part), d = self.tree.query_nearest(points, return_distance=True, all_matches=False)
        dist[src] = d
        lines = shapely.shortest_line(points[src], self.parts[part])
        # each line runs from the query point to the nearest point of the part
        pts[src] = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 1, :]
        return dist, pts

    def ray_hits(self, xy: Floats, cos: Floats, sin: Floats, reach: float) -> Floats:
        """Distance [m] along each ray (row i: from xy[i] along the unit vectors (cos[i], sin[i])) to
        the first point of O's boundary, inf where it meets none; exact for every hit within `reach`
        (edges farther than that from a robot are not tried). Robot by robot, edge by edge, beam by
        beam, in blocks: the same floats whichever robots are asked together."""
        out = np.full(cos.shape, np.inf)
        if self.edge_tree is None or len(xy) == 0:
            return out
        rob, edge = self.edge_tree.query(shapely.points(xy), predicate="dwithin", distance=reach)
        order = np.argsort(rob, kind="stable")
        rob, edge = rob[order], edge[order]
        step = max(1, _RAY_CELLS // cos.shape[1])
        for lo in range(0, len(rob), step):
            r, e = rob[lo : lo + step], self.edges[edge[lo : lo + step]]
            c, s = cos[r], sin[r]
            ex, ey = (e[:, 2] - e[:, 0])[:, None], (e[:, 3] - e[:, 1])[:, None]
            wx, wy = (e[:, 0] - xy[r, 0])[:, None], (e[:, 1] - xy[r, 1])[:, None]
            # p + t*d = a + u*(b - a), solved by Cramer's rule: t along the ray, u along the edge
            with np.errstate(divide="ignore", invalid="ignore"):
                denom = c * ey - s * ex
                t = (wx * ey - wy * ex) / denom
                u = (wx * s - wy * c) / denom
            # a ray along its edge (denom 0) meets it first at an end, which the next edge holds
            hit = (denom != 0.0) & (t >= 0.0) & (u >= -_ON_EDGE) & (u <= 1.0 + _ON_EDGE)
            t = np.where(hit, t, np.inf)
            who, first = np.unique(r, return_index=True)
            out[who] = np.minimum(out[who], np.minimum.reduceat(t, first, axis=0))
        return out
