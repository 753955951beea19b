"""Uniform-grid cell lists: the broad phase that keeps neighbour queries at O(N·k), not O(N²).

Items (points, or boxes that may cover several cells) are filed under integer cell keys;
a query visits only the cells its box overlaps. What comes back is a superset of the true
neighbours: callers apply their own exact test to every candidate and put the survivors in
a canonical order (`canonical`), so no result depends on the cell size, on the order in
which cells are visited, or on whether the grid was used at all. Memory is that of the
candidates, O(N·k); nothing is N×N unless the answer is (or N×M is below SMALL).
"""

from __future__ import annotations

import functools
import math

import numpy as np

MAX_CELLS = 1 << 20  # cells per axis at most, so (ix, iy) packs into one int64 key
SLACK = 1e-6  # queries grow by this fraction of the grid's span: rounding never loses a candidate
SMALL = 1 << 16  # up to this many query-item pairs, test them all at once: cheaper than cells
FILED_PER_ITEM = 64  # a grid files at most this many cells per item on average (big boxes coarsen it)
DENSE_PER_ITEM = 16  # up to this many cells per item, a table of every cell finds a query's cells
_ALL_FOUR = np.uint32(0x01010101)  # four True bools read as one word (in either byte order)
FEW_PAIRS = 128  # up to this many query-item pairs, `meets` tests all four sides in one comparison


def ragged(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner, rank) of each of sum(counts) entries: owner k repeated counts[k] times, ranks 0.."""
    counts = np.asarray(counts, dtype=np.int64)
    owner = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    return owner, np.arange(len(owner)) - first[owner]


def grown(reach, span: float):
    """reach (a number or an array) with the slack every candidate search adds, so rounding
    never loses a candidate."""
    if isinstance(reach, int | float):  # the common case, spared numpy's dispatch
        return reach + SLACK * (1.0 + span + (reach if math.isfinite(reach) else 0.0))
    finite = np.where(np.isfinite(reach), reach, 0.0) if np.ndim(reach) else (reach if math.isfinite(reach) else 0.0)
    return reach + SLACK * (1.0 + span + finite)


def canonical(query: np.ndarray, item: np.ndarray, items: int) -> np.ndarray:
    """Row order that sorts pairs by (query, item) and drops repeated pairs (items < `items`)."""
    key = query.astype(np.int64) * max(items, 1) + item
    order = np.argsort(key)
    ordered = key[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = ordered[1:] != ordered[:-1]
    return order[first]


class CellLists:
    """Items filed by the cells their boxes overlap; the cells are built on the first query
    that needs them and kept, so a static set of items is filed once."""

    def __init__(self, boxes, cell: float):
        """Boxes (M, 4) xmin, ymin, xmax, ymax; aim for a cell about the query reach."""
        self.boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        self.count = len(self.boxes)
        self._cell = float(cell)
        self._built = False
        self._points = False  # items are points: no box test after the cells (callers test exactly)
        self._slot: np.ndarray | None = None  # cell key -> its index in keys (-1: empty), if few cells
        self.origin = self.boxes[:, :2].min(axis=0) if self.count else np.zeros(2)
        self.extent = self.boxes[:, 2:].max(axis=0) - self.origin if self.count else np.zeros(2)
        self.span = float(self.extent.max())  # for the query slack

    @functools.cached_property
    def _corners(self) -> np.ndarray:
        """(M, 4) xmin, ymin, -xmax, -ymax: a box meets a query box when all four are <= the
        query's xmax, ymax, -xmin, -ymin (negation is exact: the floats compare as `_meets`'s).
        Made on first use: only few pairs are tested so, and grids of points are made every tick."""
        return np.concatenate([self.boxes[:, :2], -self.boxes[:, 2:]], axis=1)

    @staticmethod
    def of_points(points, cell: float) -> CellLists:
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        grid = CellLists(np.hstack([points, points]), cell)
        grid._points = True
        return grid

    def _build(self) -> None:
        boxes = self.boxes
        cell = self._cell
        if not cell <= self.span:  # an infinite reach (or one past the items' span): one cell holds all
            cell = self.span
        cell = max(cell, self.span / (MAX_CELLS - 1))
        cell = cell if cell > 0.0 else 1.0  # every item at one point and a zero reach
        size = boxes[:, 2:] - boxes[:, :2]
        while np.prod(size / cell + 2.0, axis=1).sum() > FILED_PER_ITEM * self.count:
            cell *= 2.0
        self.cell = cell
        self.shape = (np.floor(self.extent / self.cell).astype(np.int64) + 1).tolist()
        item, key = self._cells_of(boxes)
        order = np.argsort(key, kind="stable")  # items stay ascending within a cell
        key = key[order]
        new_cell = np.flatnonzero(np.diff(key, prepend=-1))
        self.keys = key[new_cell]
        self.starts = np.append(new_cell, len(key))
        cells = self.shape[0] * self.shape[1]
        if cells <= DENSE_PER_ITEM * self.count:
            self._slot = np.full(cells, -1)
            self._slot[self.keys] = np.arange(len(self.keys))
        self.items = item[order]
        self._built = True

    def _index_range(self, lo, hi, axis: int) -> tuple[np.ndarray, np.ndarray]:
        """First and last cell along an axis overlapped by [lo, hi]; last < first when none."""
        edge = self.shape[axis]
        scaled_lo = np.clip((lo - self.origin[axis]) / self.cell, -1.0, edge)
        scaled_hi = np.clip((hi - self.origin[axis]) / self.cell, -1.0, edge)
        first = np.maximum(np.floor(scaled_lo).astype(np.int64), 0)
        last = np.minimum(np.floor(scaled_hi).astype(np.int64), edge - 1)
        return first, last

    def _cell_ranges(self, boxes: np.ndarray):
        """First cell (ix, iy) each box overlaps, how many it spans along y, and how many in all."""
        x0, x1 = self._index_range(boxes[:, 0], boxes[:, 2], 0)
        y0, y1 = self._index_range(boxes[:, 1], boxes[:, 3], 1)
        high = np.maximum(y1 - y0 + 1, 0)
        return x0, y0, high, np.maximum(x1 - x0 + 1, 0) * high

    def _cells_of(self, boxes: np.ndarray, ranges=None) -> tuple[np.ndarray, np.ndarray]:
        """(box, cell key) for every cell each box overlaps, grouped by box in order."""
        x0, y0, high, counts = self._cell_ranges(boxes) if ranges is None else ranges
        box, rank = ragged(counts)
        ix = x0[box] + rank // high[box]
        iy = y0[box] + rank % high[box]
        return box, ix * self.shape[1] + iy

    def near(self, points, reach) -> tuple[np.ndarray, np.ndarray]:
        """(query, item) pairs including every item whose box comes within reach of each point
        along both axes: a superset of those within reach, for the caller's exact test.

        reach is a scalar or one per point, >= 0 (inf finds everything). Pairs are grouped by
        query, ascending, in no particular order within a query; an item filed in several
        cells (a box) can appear more than once. Boxes in the cells visited are box-tested;
        points are left to the caller's test, which costs no more.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(points) * self.count <= SMALL:  # test every pair at once
            query, item = self.meets(points, reach).nonzero()
            return query, item
        lo, hi = self._query_boxes(points, reach)
        query, item = self._candidates(np.column_stack([lo, hi]))
        if self._points:
            return query, item
        meets = np.flatnonzero(_meets(self.boxes[item], lo[query], hi[query]))
        return query[meets], item[meets]

    def meets(self, points, reach) -> np.ndarray:
        """(N, M) whether item m's box comes within reach of point n along both axes: the test
        `near` applies pair by pair, as one matrix (for a caller that works on all pairs)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(points) * self.count > FEW_PAIRS:  # four passes over the pairs cost less than the calls
            lo, hi = self._query_boxes(points, reach)
            return _meets(self.boxes[None], lo[:, None], hi[:, None])
        grown_reach = grown(reach, self.span)
        if isinstance(grown_reach, np.ndarray):  # one reach per point
            grown_reach = grown_reach.reshape(-1, 1)
        # Each query box as xmax, ymax, -xmin, -ymin: -(p - reach) is reach - p to the bit.
        query = np.concatenate([points + grown_reach, grown_reach - points], axis=1)
        # The four comparisons of a pair are four adjacent bools (bytes 0 or 1): all hold
        # when, read as one 32-bit word, they are all ones, whatever the byte order.
        sides = self._corners <= query[:, None, :]  # (N, M, 4), C order
        meets: np.ndarray = sides.view(np.uint32)[..., 0] == _ALL_FOUR
        return meets

    def _query_boxes(self, points: np.ndarray, reach) -> tuple[np.ndarray, np.ndarray]:
        """Each point's query box [lo, hi], grown by the slack (reach: one for all, or one each)."""
        grown_reach = np.reshape(grown(reach, self.span), (-1, 1))
        return points - grown_reach, points + grown_reach

    def _candidates(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(query, item) of the items filed in the cells each query box overlaps, or of every
        item where that would cost more than all the pairs."""
        pairs = len(queries) * self.count
        if not self._built:
            self._build()
        ranges = self._cell_ranges(queries)
        if ranges[3].sum() > pairs:  # a reach far beyond the cell
            return np.divmod(np.arange(pairs), self.count)
        query, key = self._cells_of(queries, ranges)
        if self._slot is not None:
            at = self._slot[key]
            found = np.flatnonzero(at >= 0)
        else:
            at = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
            found = np.flatnonzero(self.keys[at] == key)
        query, at = query[found], at[found]
        first = self.starts[at]
        entry, rank = ragged(self.starts[at + 1] - first)
        return query[entry], self.items[first[entry] + rank]


def _meets(box: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether boxes (..., 4) meet the query boxes [lo, hi] (..., 2), broadcasting."""
    return (
        (box[..., 0] <= hi[..., 0])
        & (box[..., 2] >= lo[..., 0])
        & (box[..., 1] <= hi[..., 1])
        & (box[..., 3] >= lo[..., 1])
    )
