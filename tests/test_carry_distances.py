"""sim_world/carry.py distances (an STRtree of the obstacle's parts) against shapely.distance to the
whole geometry, which it stands in for: the same floats on random obstacles and footprints."""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_world.carry import distances

# millimetres, as a scenario gives them: no subnormal offsets that GEOS itself warns about
coordinate = st.floats(-20.0, 20.0, allow_nan=False).map(lambda v: round(v, 3))
triangle = st.lists(st.tuples(coordinate, coordinate), min_size=3, max_size=3)
box = st.tuples(
    coordinate,
    coordinate,
    st.floats(0.1, 6.0).map(lambda v: round(v, 3)),
    st.floats(0.1, 6.0).map(lambda v: round(v, 3)),
)


def _box(x: float, y: float, w: float, h: float) -> shapely.Polygon:
    return shapely.box(x, y, x + w, y + h)


@settings(max_examples=150, deadline=None)
@given(st.lists(box, min_size=1, max_size=8), st.lists(triangle, max_size=3), st.lists(box, max_size=12))
def test_distances_are_shapely_distance_to_the_whole_obstacle(obstacles, triangles, footprints):
    parts = [_box(*b) for b in obstacles] + [shapely.Polygon(t).buffer(0) for t in triangles]
    obstacle = shapely.union_all([p for p in parts if not p.is_empty])  # overlapping parts merge
    shapes = np.array([_box(*b) for b in footprints], dtype=object)
    expected = shapely.distance(shapes, obstacle) if len(shapes) else np.empty(0)
    assert np.array_equal(distances(shapes, obstacle), expected)
