"""Static obstacle geometry: signed surface distances, ray casts and nearest points.

Every query is evaluated on flat (query, candidate) pairs: a uniform grid (core/grid.py)
proposes the obstacles and bodies that can be within reach and the exact arithmetic here
decides, so the cost grows with the neighbours found, not with N x obstacles or N².
For a few agents, where each numpy call's fixed cost outweighs its work, ray casts and surface
distances take every (query, candidate) pair at once instead, masked to the same candidates
and with the same arithmetic and tie rules, so the floats do not depend on the path taken.
Units are metres and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarmrt.core import grid, rays
from swarmrt.core.grid import CellLists, canonical, grown, ragged

_BOUNDS_WALLS = 4  # left, bottom, right, top: each wall is a separate obstacle
_GRID_CELLS = 256  # an obstacle grid's cells are at least 1/256 of the bounds' longer side
_GRIDS_KEPT = 16  # obstacle grids (and other tables by query reach) kept, one per reach


def kept(table: dict, key, make):
    """`table[key]`, made by `make()` the first time; a table of _GRIDS_KEPT entries is
    emptied first (a run asks for few reaches: this only bounds a caller that varies them)."""
    value = table.get(key)
    if value is None:
        if len(table) >= _GRIDS_KEPT:
            table.clear()
        value = table[key] = make()
    return value


_INWARD = np.array([1.0, 1.0, -1.0, -1.0])  # each bounds wall's (left, bottom, right, top) inward direction
_DENSE_PAIRS = 8192  # up to this many (origin, candidate) pairs, a ray cast finds its candidates as matrices
_DENSE_SURFACE = 2048  # up to this many (point, circle or edge) pairs, a surface query does
_ROUNDING = 1e-9  # free cells keep this much more clear (relative to the coordinates) than rounding needs


def wrap_angle(angles):
    """Wrap angles to (-pi, pi] so bearings compare and print consistently."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angles, dtype=float), 2.0 * np.pi)
    # mod can round up to exactly 2*pi for tiny negative inputs, giving -pi.
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)


def wall_rectangle(a, b, thickness: float) -> np.ndarray:
    """Rectangle (4, 2) of a wall from a to b: centred on the segment, ends flush with a and b."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    length = np.hypot(*(b - a))
    if length == 0.0:
        raise ValueError("wall_rectangle: a and b coincide, the wall has no direction")
    normal = np.array([a[1] - b[1], b[0] - a[0]]) / length
    offset = 0.5 * thickness * normal
    return np.array([a + offset, b + offset, b - offset, a - offset])


def _closest_on_segments(px, py, ax, ay, bx, by):
    """Closest points (cx, cy) of segments a→b to points, elementwise; degenerate segments act as points."""
    ex = bx - ax
    ey = by - ay
    length_sq = np.maximum(ex * ex + ey * ey, np.finfo(float).tiny)
    fraction = np.clip(((px - ax) * ex + (py - ay) * ey) / length_sq, 0.0, 1.0)
    return ax + fraction * ex, ay + fraction * ey


def closest_points_on_segments(points, starts, ends) -> np.ndarray:
    """Closest point (N, S, 2) of every segment to every point; degenerate segments act as points."""
    points = np.asarray(points, dtype=float)
    starts = np.asarray(starts, dtype=float)
    ends = np.asarray(ends, dtype=float)
    cx, cy = _closest_on_segments(points[:, 0, None], points[:, 1, None], *starts.T, *ends.T)
    return np.stack([cx, cy], axis=-1)


def _crossings(px, py, ax, ay, bx, by) -> np.ndarray:
    """Whether a ray from each point towards +x crosses each edge a→b: the even-odd rule's count."""
    rise = by - ay
    run_per_rise = np.divide(bx - ax, rise, out=np.zeros_like(rise), where=rise != 0.0)
    straddles = (ay > py) != (by > py)
    return straddles & (px < ax + (py - ay) * run_per_rise)


def point_in_polygon(points, polygon) -> np.ndarray:
    """(N,) even-odd inside test of points against one polygon (either winding)."""
    polygon = np.asarray(polygon, dtype=float)
    points = np.asarray(points, dtype=float)
    ax, ay = polygon.T
    bx, by = np.roll(polygon, -1, axis=0).T
    crossings = _crossings(points[:, 0, None], points[:, 1, None], ax, ay, bx, by)
    return np.logical_xor.reduce(crossings, axis=1)


def _ray_circle_hits(origins, ux, uy, owner, discs, max_range: float):
    """(N, R) nearest entry of each origin's rays into its discs (rows grouped by owner)."""
    dx = discs[:, 0] - origins[owner, 0]
    dy = discs[:, 1] - origins[owner, 1]
    centre_sq = dx * dx + dy * dy
    radius = discs[:, 2]
    near = np.flatnonzero(centre_sq <= rays.disc_reach_sq(radius, max_range))
    owner, radius = owner[near], radius[near]
    clearance = centre_sq[near] - radius * radius
    entry = rays.ray_circle_entry(dx[near, None], dy[near, None], ux[owner], uy[owner], clearance[:, None])
    return _min_per_owner(owner, entry, ux.shape)


def _runs(group: np.ndarray) -> np.ndarray:
    """Where each run of equal values begins in `group` (rows grouped by a key)."""
    if not len(group):
        return np.empty(0, dtype=np.int64)
    return np.flatnonzero(np.concatenate([[True], group[1:] != group[:-1]]))


def _run_min(values: np.ndarray, start: np.ndarray, run: np.ndarray, rank: np.ndarray):
    """Per run of rows (beginning at `start`; `run` is each row's): the row holding the minimum,
    the lowest `rank` winning ties, as argmin would in rank order; repeated rows are identical,
    so any will do."""
    if not len(start):
        return start[:0]
    attains = values == np.minimum.reduceat(values, start)[run]
    lowest = np.minimum.reduceat(np.where(attains, rank, np.iinfo(np.int64).max), start)
    rows = np.where(attains & (rank == lowest[run]), np.arange(len(values)), len(values))
    return np.minimum.reduceat(rows, start)


def _min_per_owner(owner, values, shape):
    """Minimum of the value rows (P, R) of each owner (rows grouped by owner); inf for owners
    without. Adding 0.0 turns a -0.0 minimum into 0.0, so the row order never shows."""
    result = np.full(shape, np.inf)
    if len(owner):
        first = _runs(owner)
        result[owner[first]] = np.minimum.reduceat(values, first, axis=0) + 0.0
    return result


def _merged(owners: list[np.ndarray], rows: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Lists of (owner, row), each grouped by owner, merged into one grouped by owner: per
    owner the lists' rows in list order (a stable sort, spared when one list holds all)."""
    filled = [k for k, owner in enumerate(owners) if len(owner)]
    if len(filled) <= 1:
        k = filled[0] if filled else 0
        return owners[k], rows[k]
    owner = np.concatenate(owners)
    order = np.argsort(owner, kind="stable")
    return owner[order], np.concatenate(rows)[order]


def _fill_deepest(signed, surface, query, obstacle, value, at) -> None:
    """Per query (rows grouped by query), in place: the lowest value and its surface point,
    the lowest-numbered obstacle winning ties."""
    start = _runs(query)
    run = np.repeat(np.arange(len(start)), np.diff(start, append=len(query)))
    best = _run_min(value, start, run, obstacle)
    signed[query[start]] = value[best]
    surface[query[start]] = at[best]


def _deepest(signed, surface, value, at, allowed) -> None:
    """Per point (rows of value (N, K), surface points at = (x, y) alike), in place: the lowest
    value among those `allowed` (None: all) and its surface point, the first winning ties."""
    masked = value if allowed is None else np.where(allowed, value, np.inf)
    best = np.arange(len(value)), masked.argmin(axis=1)
    some = slice(None) if allowed is None else allowed.any(axis=1)
    signed[some] = value[best][some]
    surface[some, 0] = at[0][best][some]
    surface[some, 1] = at[1][best][some]


def _unit_or_x(dx, dy):
    """Unit vectors of (dx, dy), with +x where the vector is zero so coincident points stay defined."""
    norm = np.sqrt(dx * dx + dy * dy)
    safe = np.where(norm > 0.0, norm, 1.0)
    return np.where(norm > 0.0, dx / safe, 1.0), np.where(norm > 0.0, dy / safe, 0.0), norm


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Static obstacles of a world in array form, built once.

    Obstacles are numbered circles first (point obstacles included), then polygons, then the
    four bounds walls (left, bottom, right, top); every flat result is ordered by query, then
    by that number.
    """

    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax: walls, free space inside
    circles: np.ndarray  # (C, 3) cx, cy, radius (radius 0 = a "point" obstacle)
    polygons: tuple[np.ndarray, ...]  # each (V, 2), closed implicitly, either winding
    edges: np.ndarray  # (E, 4) ax, ay, bx, by: every polygon edge
    edge_polygon: np.ndarray  # (E,) index of the polygon each edge belongs to, ascending
    # Derived in __post_init__. Segments are the polygon edges then the bounds walls' inner faces.
    _segments: np.ndarray = field(init=False, repr=False)
    _first_edge: np.ndarray = field(init=False, repr=False)  # (P + 1,) polygon p: [first[p], first[p+1])
    _boxes: np.ndarray = field(init=False, repr=False)  # (C + P, 4) bounding boxes, for the grid
    _solid: np.ndarray = field(init=False, repr=False)  # indices of the circles of radius > 0
    _solid_discs: np.ndarray = field(init=False, repr=False)  # (S, 3) those circles
    _circle_reaches: dict = field(init=False, repr=False)  # max_range -> (S,) rays.disc_reach_sq of them
    _ray_slots: dict = field(init=False, repr=False)  # a cast's (N, R) -> each ray's flat index
    _segment_rays: np.ndarray = field(init=False, repr=False)  # (S, 4) each segment's ax, ay, bx - ax, by - ay
    _edge_box: np.ndarray = field(init=False, repr=False)  # (E,) each polygon edge's box in _boxes
    _polygon_edges: np.ndarray = field(init=False, repr=False)  # (P, V) each polygon's edges, padded
    _polygon_ends: tuple = field(init=False, repr=False)  # their ax, ay, bx, by, each (P, V)
    _polygon_real: np.ndarray = field(init=False, repr=False)  # (P, V) False where padded
    _grids: dict = field(init=False, repr=False)  # grid cell size -> CellLists of _boxes
    _free_tables: dict = field(init=False, repr=False)  # max_range -> _free_cells
    _bounds_corners: np.ndarray = field(init=False, repr=False)  # (2, 2) xmin, ymin; xmax, ymax
    _span: float = field(init=False, repr=False)  # the bounds' longer side
    _cell_floor: float = field(init=False, repr=False)  # the smallest cell (and first reach) used

    @staticmethod
    def build(bounds, circles=(), polygons=()) -> Obstacles:
        """Validate world obstacles and derive the edge arrays every query uses."""
        xmin, ymin, xmax, ymax = (float(v) for v in bounds)
        if not (xmin < xmax and ymin < ymax):
            raise ValueError(f"bounds must be xmin < xmax and ymin < ymax, got {bounds}")
        circles = np.array(circles, dtype=float).reshape(-1, 3)
        if np.any(circles[:, 2] < 0.0):
            raise ValueError("circle radius must be >= 0")
        polygons = tuple(np.array(p, dtype=float) for p in polygons)
        for polygon in polygons:
            if polygon.ndim != 2 or polygon.shape[1] != 2 or len(polygon) < 3:
                raise ValueError(f"polygon must be (V>=3, 2), got shape {polygon.shape}")
        edges = np.vstack([np.hstack([p, np.roll(p, -1, axis=0)]) for p in polygons] or [np.empty((0, 4))])
        vertex_counts = np.array([len(p) for p in polygons], dtype=int)
        edge_polygon = np.repeat(np.arange(len(polygons)), vertex_counts)
        for array in (circles, edges, edge_polygon, *polygons):
            array.setflags(write=False)
        return Obstacles((xmin, ymin, xmax, ymax), circles, polygons, edges, edge_polygon)

    def __post_init__(self):
        xmin, ymin, xmax, ymax = self.bounds
        walls = np.array(
            [
                [xmin, ymin, xmin, ymax],
                [xmin, ymin, xmax, ymin],
                [xmax, ymin, xmax, ymax],
                [xmin, ymax, xmax, ymax],
            ]
        )
        centres, radius = self.circles[:, :2], self.circles[:, 2:]
        solid = np.flatnonzero(self.circles[:, 2] > 0.0)
        boxes = [np.hstack([centres - radius, centres + radius])]
        boxes += [np.concatenate([p.min(axis=0), p.max(axis=0)])[None] for p in self.polygons]
        derived = {
            "_segments": np.vstack([self.edges, walls]),
            "_first_edge": np.searchsorted(self.edge_polygon, np.arange(len(self.polygons) + 1)),
            "_boxes": np.vstack(boxes),
            "_solid": solid,  # circles rays can hit
            "_solid_discs": self.circles[solid],
            "_circle_reaches": {},
            "_ray_slots": {},
            "_edge_box": len(self.circles) + self.edge_polygon,
            "_grids": {},
            "_free_tables": {},
            "_bounds_corners": np.array([[xmin, ymin], [xmax, ymax]]),
            "_span": max(xmax - xmin, ymax - ymin),
            "_cell_floor": max(xmax - xmin, ymax - ymin) / _GRID_CELLS,
        }
        segments = derived["_segments"]
        derived["_segment_rays"] = np.column_stack([segments[:, :2], segments[:, 2:] - segments[:, :2]])
        for name, value in derived.items():
            object.__setattr__(self, name, value)
        for name, value in self._polygon_table().items():
            object.__setattr__(self, name, value)

    def _polygon_table(self) -> dict:
        """Every polygon's edges as a (P, V) table for the dense queries: a polygon with fewer
        than V edges repeats its last, which `_polygon_real` leaves out of the inside test."""
        first = self._first_edge if len(self.polygons) else np.zeros(1, dtype=np.int64)
        counts = np.diff(first)
        width = np.arange(counts.max() if len(counts) else 0)
        edges = first[:-1, None] + np.minimum(width, counts[:, None] - 1)
        ends = self._segments[edges] if edges.size else np.empty((0, 0, 4))
        return {
            "_polygon_edges": edges,
            "_polygon_ends": tuple(np.ascontiguousarray(ends[..., k]) for k in range(4)),
            "_polygon_real": width < counts[:, None],
        }

    def _near(self, points, reach: float):
        """(query, obstacle) of the circles and polygons that can be within reach of each point or
        contain it: a superset (the grid's cells), grouped by query, repeats possible."""
        count = len(self._boxes)
        if not math.isfinite(reach):
            return np.divmod(np.arange(len(points) * count), max(count, 1))
        return self._grid(reach).near(points, reach)

    def _grid(self, reach: float) -> CellLists:
        """The grid of the obstacles' boxes for queries of this reach, built once per reach."""
        cell = max(reach, self._cell_floor)
        return kept(self._grids, cell, lambda: CellLists(self._boxes, cell))

    def _free_points(self, points, max_range: float) -> np.ndarray:
        """(N,) whether each point lies in a cell of `_free_cells(max_range)`: then _surface_within's
        exact test finds nothing near it either, so its answer is known without it."""
        edges_x, edges_y, free = self._free_cells(max_range)
        in_free: np.ndarray = free[np.searchsorted(edges_x, points[:, 0]), np.searchsorted(edges_y, points[:, 1])]
        return in_free

    def _free_cells(self, max_range: float):
        """(x edges, y edges, free) of a table over the bounds, made once per max_range: cell
        (i, j) spans edges [i - 1, i] x [j - 1, j] (searchsorted finds it) and is free where no
        point in it can meet an obstacle's box or come within max_range of a bounds wall's line,
        as _surface_within tests them (with their slack, and a margin for their rounding).
        Beyond the edges (the first and last row and column) nothing is free."""
        return kept(self._free_tables, max_range, lambda: self._make_free_cells(max_range))

    def _make_free_cells(self, max_range: float):
        xmin, ymin, xmax, ymax = self.bounds
        cell = self._cell_floor
        edges = [lo + cell * np.arange(math.ceil((hi - lo) / cell) + 1) for lo, hi in ((xmin, xmax), (ymin, ymax))]
        margin = _ROUNDING * (1.0 + max(map(abs, self.bounds)) + max_range)
        box_reach = grown(max_range, self._grid(max_range).span) + margin
        wall_reach = grown(max_range, self._span) + margin
        blocked = []
        for axis, (edge, lo, hi) in enumerate(zip(edges, (xmin, ymin), (xmax, ymax))):
            low, high = edge[:-1], edge[1:]  # each cell's extent along the axis
            box_low, box_high = self._boxes[:, axis, None], self._boxes[:, axis + 2, None]
            near_box = (box_low <= high + box_reach) & (box_high >= low - box_reach)
            blocked.append((near_box.astype(np.int64), (low - lo <= wall_reach) | (hi - high <= wall_reach)))
        (near_x, wall_x), (near_y, wall_y) = blocked
        free = np.zeros((len(edges[0]) + 1, len(edges[1]) + 1), dtype=bool)
        free[1:-1, 1:-1] = ((near_x.T @ near_y) == 0) & ~wall_x[:, None] & ~wall_y
        return edges[0], edges[1], free

    def _split(self, query, obstacle):
        """Candidate pairs split into (query, circle) and (query, polygon)."""
        is_circle = obstacle < len(self.circles)
        polygon = obstacle[~is_circle] - len(self.circles)
        return (query[is_circle], obstacle[is_circle]), (query[~is_circle], polygon)

    def _edges_of(self, polygon):
        """(pair, edge) rows: every edge of each polygon in turn, and where each one's rows start."""
        first = self._first_edge[polygon]
        counts = self._first_edge[polygon + 1] - first
        pair, rank = ragged(counts)
        return pair, first[pair] + rank, np.cumsum(counts) - counts

    def _circle_surface(self, points, circle):
        """Signed distance (K,) from points (K, 2) to circles (K,) and the nearest surface points."""
        cx, cy, radius = self.circles[circle].T
        ux, uy, centre_distance = _unit_or_x(points[:, 0] - cx, points[:, 1] - cy)
        return centre_distance - radius, np.column_stack([cx + radius * ux, cy + radius * uy])

    def _polygon_surface(self, points, query, polygon):
        """For (point, polygon) pairs: unsigned distance to the boundary, the closest boundary point
        (the first edge's on ties) and whether the point is inside (even-odd)."""
        pair, edge, start = self._edges_of(polygon)
        if not len(pair):
            return np.empty(0), np.empty((0, 2)), np.empty(0, dtype=bool)
        px = points[query[pair], 0]
        py = points[query[pair], 1]
        ax, ay, bx, by = self._segments[edge].T
        cx, cy = _closest_on_segments(px, py, ax, ay, bx, by)
        dx = px - cx
        dy = py - cy
        distance = np.sqrt(dx * dx + dy * dy)
        nearest = _run_min(distance, start, pair, edge)
        inside = np.logical_xor.reduceat(_crossings(px, py, ax, ay, bx, by), start)
        return distance[nearest], np.column_stack([cx[nearest], cy[nearest]]), inside

    def _wall_surface(self, points):
        """Distance (N, 4) to each bounds wall and the closest points (N, 4, 2)."""
        px = points[:, 0, None]
        py = points[:, 1, None]
        cx, cy = _closest_on_segments(px, py, *self._segments[-_BOUNDS_WALLS:].T)
        dx = px - cx
        dy = py - cy
        return np.sqrt(dx * dx + dy * dy), np.stack([cx, cy], axis=-1)

    def _wall_gaps(self, points) -> np.ndarray:
        """(N, 4) distance of each point from each bounds wall's line (left, bottom, right, top),
        negative on the outer side."""
        return self._wall_offsets(points) * _INWARD

    def _wall_offsets(self, points) -> np.ndarray:
        """(N, 4) each point's x - xmin, y - ymin, x - xmax, y - ymax: the wall gaps up to sign."""
        return (points[:, None] - self._bounds_corners).reshape(-1, _BOUNDS_WALLS)

    def _walls_within(self, points, reach: float) -> np.ndarray:
        """(N, 4) whether each bounds wall's line lies within reach of each point."""
        return np.abs(self._wall_offsets(points)) <= grown(reach, self._span)

    def _outside_bounds(self, points) -> np.ndarray:
        xmin, ymin, xmax, ymax = self.bounds
        x = points[:, 0]
        y = points[:, 1]
        return (x < xmin) | (x > xmax) | (y < ymin) | (y > ymax)

    def surface_distance(self, points, max_range: float = np.inf):
        """Signed distance (N,) to the nearest obstacle surface and that surface point (N, 2).

        Negative inside a circle or polygon or outside the bounds; where obstacles overlap the
        deepest one decides (the lowest-numbered on ties). For a point inside a polygon the
        closest point is on its boundary. Where the nearest surface is farther than max_range the
        distance is inf and the point nan: only obstacles near each point are looked at.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if math.isfinite(max_range):
            return self._surface_within(points, max_range)
        # Search outwards: a point is done once its nearest surface lies within the reach looked
        # at, since nothing farther can be nearer. The bounds are never farther than half their
        # span from a point inside them (and a point outside is negative), so few rounds do.
        distance = np.empty(len(points))
        surface = np.empty((len(points), 2))
        pending = np.arange(len(points))
        reach = self._cell_floor if len(points) * len(self._boxes) > grid.SMALL else np.inf
        while len(pending):
            reach = reach if reach < self._span else np.inf  # the last round looks at everything
            found, at = self._surface_within(points[pending], reach)
            done = ~(found > reach)
            distance[pending[done]] = found[done]
            surface[pending[done]] = at[done]
            pending = pending[~done]
            reach *= 4.0
        return distance, surface

    def _surface_within(self, points, max_range: float):
        """surface_distance looking only at the obstacles that can be within max_range; the points
        in free cells (nothing within max_range) are answered without the search."""
        free = self._free_points(points, max_range) if math.isfinite(max_range) else None
        if free is None or not free.any():
            return self._surface_search(points, max_range)
        distance, surface = np.full(len(points), np.inf), np.full((len(points), 2), np.nan)
        rest = (~free).nonzero()[0]
        if len(rest):
            distance[rest], surface[rest] = self._surface_search(points[rest], max_range)
        return distance, surface

    def _surface_search(self, points, max_range: float):
        """_surface_within's search: each point's deepest circle, polygon and bounds wall."""
        dense = len(points) * (len(self.circles) + self._polygon_edges.size) <= _DENSE_SURFACE
        if dense:  # the candidates as a matrix (None: all)
            candidate = self._grid(max_range).meets(points, max_range) if math.isfinite(max_range) else None
            nothing = candidate is not None and not candidate.any()
        else:
            query, obstacle = self._near(points, max_range)
            nothing = not len(query)
        if nothing and (self._wall_gaps(points) > grown(max_range, self._span)).all():
            # No obstacle can be within max_range and every point is inside the bounds, farther
            # than that from each wall's line: nothing is near.
            return np.full(len(points), np.inf), np.full((len(points), 2), np.nan)
        rows = np.arange(len(points))
        # Each point's deepest circle, deepest polygon and the bounds, in obstacle order.
        signed = np.full((len(points), 3), np.inf)
        surface = np.full((len(points), 3, 2), np.nan)
        if dense:
            self._fill_dense(points, candidate, signed, surface)
        else:
            (cq, circle), (pq, polygon) = self._split(query, obstacle)
            if len(cq):  # no candidates, nothing to fill: the arrays are spared
                _fill_deepest(signed[:, 0], surface[:, 0], cq, circle, *self._circle_surface(points[cq], circle))
            if len(pq):
                polygon_distance, polygon_surface, inside = self._polygon_surface(points, pq, polygon)
                polygon_signed = np.where(inside, -polygon_distance, polygon_distance)
                _fill_deepest(signed[:, 1], surface[:, 1], pq, polygon, polygon_signed, polygon_surface)
        wall_distance, wall_surface = self._wall_surface(points)
        wall = wall_distance.argmin(axis=1)
        bounds_distance = wall_distance[rows, wall]
        signed[:, 2] = np.where(self._outside_bounds(points), -bounds_distance, bounds_distance)
        surface[:, 2] = wall_surface[rows, wall]
        kind = signed.argmin(axis=1)
        distance = signed[rows, kind]
        beyond = distance > max_range
        return np.where(beyond, np.inf, distance), np.where(beyond[:, None], np.nan, surface[rows, kind])

    def _fill_dense(self, points, candidate, signed, surface) -> None:
        """_surface_within's deepest circle and polygon of few points, every (point, obstacle) pair
        at once (`candidate` (N, C + P), None for all, masks the sparse path's candidates), with its
        arithmetic and tie rules (the first edge, the lowest-numbered obstacle): the same floats."""
        px, py = points[:, 0, None], points[:, 1, None]
        count = len(self.circles)
        allowed = None if candidate is None else candidate[:, :count]
        if count and (allowed is None or allowed.any()):
            cx, cy, radius = self.circles.T
            ux, uy, centre_distance = _unit_or_x(px - cx, py - cy)
            at = cx + radius * ux, cy + radius * uy
            _deepest(signed[:, 0], surface[:, 0], centre_distance - radius, at, allowed)
        allowed = None if candidate is None else candidate[:, count:]
        if self.polygons and (allowed is None or allowed.any()):
            ax, ay, bx, by = self._polygon_ends  # (P, V): every polygon's edges
            qx, qy = px[..., None], py[..., None]
            cx, cy = _closest_on_segments(qx, qy, ax, ay, bx, by)
            dx = qx - cx
            dy = qy - cy
            distance = np.sqrt(dx * dx + dy * dy)
            n, polygons, width = distance.shape
            # Each (point, polygon)'s nearest edge, flat; a repeated last edge never comes first.
            pick = distance.reshape(-1, width).argmin(axis=1) + np.arange(0, n * polygons * width, width)
            nearest_distance, nearest_x, nearest_y = (a.ravel()[pick].reshape(n, polygons) for a in (distance, cx, cy))
            crossings = _crossings(qx, qy, ax, ay, bx, by) & self._polygon_real
            inside = np.logical_xor.reduce(crossings, axis=2)
            polygon_signed = np.where(inside, -nearest_distance, nearest_distance)
            _deepest(signed[:, 1], surface[:, 1], polygon_signed, (nearest_x, nearest_y), allowed)

    def contains(self, points) -> np.ndarray:
        """(N,) True strictly inside a circle (radius > 0) or polygon, or outside the bounds."""
        return self.surface_distance(points, 0.0)[0] < 0.0

    def cast_rays(
        self,
        origins,
        angles,
        max_range: float,
        bodies=None,
        body_radius: float = 0.0,
        self_index=None,
        body_pairs=None,
    ) -> np.ndarray:
        """(N, R) distance along each ray to the first surface hit; inf if none within max_range.

        Hits circles of radius > 0 (point obstacles are invisible to rays), polygon edges, the inner
        faces of the bounds, and the bodies of other agents (self_index[n] is origin n's own body).
        Circles and bodies containing the origin are ignored: only entering hits at t >= 0 count.
        Only obstacles and bodies near enough to be hit within max_range are intersected;
        body_pairs (origin, body), grouped by origin, a superset of the other bodies in reach,
        spares the search for them.
        """
        origins = np.asarray(origins, dtype=float).reshape(-1, 2)
        angles = np.asarray(angles, dtype=float)
        ux = np.cos(angles)
        uy = np.sin(angles)
        if bodies is not None:
            bodies = np.asarray(bodies, dtype=float).reshape(-1, 2)
        # The matrices' cells: every segment and circle, and the bodies when no pairs are given.
        candidates = len(self._segments) + len(self.circles)
        if bodies is not None and body_pairs is None:
            candidates += len(bodies)
        if len(origins) * candidates <= _DENSE_PAIRS:
            nearest = self._cast_dense(origins, ux, uy, max_range, bodies, body_radius, self_index, body_pairs)
        else:
            nearest = self._cast_sparse(origins, ux, uy, max_range, bodies, body_radius, self_index, body_pairs)
        return np.where(nearest <= max_range, nearest, np.inf)

    def _cast_dense(self, origins, ux, uy, max_range: float, bodies, body_radius: float, self_index, body_pairs):
        """cast_rays for few rays: the sparse path's candidates found as matrices (the grid's box
        test of every origin against every obstacle, the walls' bounds, the body pairs or else
        every other body), then its arithmetic on just the (origin, candidate) pairs they allow,
        every ray of an origin at once, and one minimum per ray: the same floats, for few rays
        in far fewer numpy calls than through the grid."""
        meets = self._grid(max_range).meets(origins, max_range)  # (N, C + P)
        walls = self._walls_within(origins, max_range)
        origin, segment = np.concatenate([meets[:, self._edge_box], walls], axis=1).nonzero()
        owners, entries = [], []
        if len(origin):
            ends = self._segment_rays[segment]
            w = ends[:, :2] - origins[origin]
            u, v = ux.take(origin, 0), uy.take(origin, 0)
            owners.append(origin)
            entries.append(rays.ray_segment_entry(w[:, :1], w[:, 1:], u, v, ends[:, 2:3], ends[:, 3:]))
        discs = self._disc_pairs(origins, meets, max_range, bodies, body_radius, self_index, body_pairs)
        if discs is not None:
            origin, dx, dy, clearance = discs
            owners.append(origin)
            entries.append(rays.ray_circle_entry(dx, dy, ux.take(origin, 0), uy.take(origin, 0), clearance))
        nearest = np.full(ux.size, np.inf)
        if owners:
            owner, entry = (np.concatenate(a) if len(a) > 1 else a[0] for a in (owners, entries))
            slots = kept(self._ray_slots, ux.shape, lambda: np.arange(ux.size).reshape(ux.shape))
            np.minimum.at(nearest, slots[owner].ravel(), entry.ravel())  # each entry's ray, flat
        return nearest.reshape(ux.shape) + 0.0  # a -0.0 minimum turns 0.0, as the sparse path's

    def _disc_pairs(self, origins, meets, max_range: float, bodies, body_radius: float, self_index, body_pairs):
        """For a dense cast, the (origin, disc) pairs within reach: the solid circles whose boxes
        `meets` (N, C + P) lets through, then the other bodies (those of body_pairs if given, as
        the sparse path takes them); as (origin (K,), then (K, 1) each: dx, dy from the origin to
        the centre and the clearance dx² + dy² - radius²), or None if there are none."""
        origin, circle = meets[:, self._solid].nonzero()
        if len(origin):
            circles = self._solid_discs[circle]
            centres, radius, reach_sq = circles[:, :2], circles[:, 2], self._circle_reach_sq(max_range)[circle]
        if bodies is not None and len(bodies):
            if body_pairs is not None:
                near, body = body_pairs
            else:
                others = np.ones((len(origins), len(bodies)), dtype=bool)
                if self_index is not None:
                    others[np.arange(len(origins)), self_index] = False
                near, body = others.nonzero()
            body_reach_sq = rays.disc_reach_sq(body_radius, max_range)
            if not len(origin):  # no circle near: bodies alone, of one radius
                origin, centres, radius, reach_sq = near, bodies[body], body_radius, body_reach_sq
            else:
                origin, centres = np.concatenate([origin, near]), np.concatenate([centres, bodies[body]])
                radius = np.concatenate([radius, np.full(len(body), body_radius)])
                reach_sq = np.concatenate([reach_sq, np.full(len(body), body_reach_sq)])
        if not len(origin):
            return None
        offset = centres - origins[origin]
        square = offset * offset
        centre_sq = square[:, 0] + square[:, 1]
        within = centre_sq <= reach_sq
        if not within.all():
            keep = np.flatnonzero(within)
            origin, offset, centre_sq = origin[keep], offset[keep], centre_sq[keep]
            radius = radius[keep] if isinstance(radius, np.ndarray) else radius
        return origin, offset[:, :1], offset[:, 1:], (centre_sq - radius * radius)[:, None]

    def _circle_reach_sq(self, max_range: float) -> np.ndarray:
        """rays.disc_reach_sq of every solid circle for rays of max_range, made once per max_range."""
        return kept(self._circle_reaches, max_range, lambda: rays.disc_reach_sq(self._solid_discs[:, 2], max_range))

    def _cast_sparse(self, origins, ux, uy, max_range: float, bodies, body_radius: float, self_index, body_pairs):
        """cast_rays on the flat (origin, candidate) pairs the grids propose."""
        (cq, circle), (pq, polygon) = self._split(*self._near(origins, max_range))
        solid = self.circles[circle, 2] > 0.0
        owners, discs = [cq[solid]], [self.circles[circle[solid]]]
        if bodies is not None:
            owner, body = _other_bodies(origins, bodies, max_range + body_radius, self_index, body_pairs)
            owners.append(owner)
            discs.append(np.column_stack([bodies[body], np.full(len(body), body_radius)]))
        # Each list is grouped by origin; merged: per origin, circles then bodies.
        owner, disc = _merged(owners, discs)
        circle_hits = _ray_circle_hits(origins, ux, uy, owner, disc, max_range)
        pair, edge, _ = self._edges_of(polygon)
        wall_owner, wall = self._walls_within(origins, max_range).nonzero()
        owner, segment = _merged([pq[pair], wall_owner], [edge, len(self.edges) + wall])
        ax, ay, ex, ey = self._segment_rays[segment].T[:, :, None]
        wx = ax - origins[owner, 0, None]
        wy = ay - origins[owner, 1, None]
        entry = rays.ray_segment_entry(wx, wy, ux[owner], uy[owner], ex, ey)
        return np.minimum(circle_hits, _min_per_owner(owner, entry, ux.shape))

    def nearest_points(self, points, max_range: float):
        """Nearest surface point of each obstacle within max_range of each query point, flattened.

        Returns owner (K,) query indices and pts (K, 2), ordered by query then obstacle number.
        Distances are unsigned: a point inside a polygon gets its boundary.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        (cq, circle), (pq, polygon) = self._split(*self._near(points, max_range))
        circle_signed, circle_surface = self._circle_surface(points[cq], circle)
        polygon_distance, polygon_surface, _ = self._polygon_surface(points, pq, polygon)
        wall_distance, wall_surface = self._wall_surface(points)
        wq, wall = np.nonzero(wall_distance <= max_range)
        near_circle = np.abs(circle_signed) <= max_range
        near_polygon = polygon_distance <= max_range
        owner = np.concatenate([cq[near_circle], pq[near_polygon], wq])
        number = np.concatenate(
            [circle[near_circle], len(self.circles) + polygon[near_polygon], len(self._boxes) + wall]
        )
        surface = np.concatenate([circle_surface[near_circle], polygon_surface[near_polygon], wall_surface[wq, wall]])
        order = canonical(owner, number, len(self._boxes) + _BOUNDS_WALLS)
        return owner[order], surface[order]


def _other_bodies(points, bodies, reach: float, self_index, pairs):
    """(query, body) candidates within reach of each query point but its own body, grouped by
    query: `pairs` if given (a superset, own bodies already left out), else found by a grid."""
    if pairs is not None:
        return pairs
    owner, body = CellLists.of_points(bodies, reach).near(points, reach)
    if self_index is not None:
        other = body != np.asarray(self_index)[owner]
        owner, body = owner[other], body[other]
    return owner, body


def nearest_bodies(points, bodies, body_radius: float, max_range: float, self_index=None, pairs=None):
    """Nearest surface point of each other body within max_range of each query point, flattened.

    Surface distance is centre distance minus body_radius. Returns owner (K,) query indices and
    pts (K, 2), ordered by query then body index; self_index[n] is query n's own body; pairs
    (query, body), grouped by query, a superset of the other bodies in reach, spares their search.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    bodies = np.asarray(bodies, dtype=float).reshape(-1, 2)
    owner, body = _other_bodies(points, bodies, max_range + body_radius, self_index, pairs)
    dx = bodies[body, 0] - points[owner, 0]
    dy = bodies[body, 1] - points[owner, 1]
    in_range = np.sqrt(dx * dx + dy * dy) - body_radius <= max_range
    order = np.flatnonzero(in_range)
    order = order[canonical(owner[order], body[order], len(bodies))]
    owner, body, dx, dy = owner[order], body[order], dx[order], dy[order]
    ux, uy, _ = _unit_or_x(dx, dy)
    return owner, bodies[body] - body_radius * np.column_stack([ux, uy])
