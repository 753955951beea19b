"""Ray intersection arithmetic, one (ray, disc or segment) pair per element: what the sparse
ray cast (flat pairs a grid proposes) and the dense one (every pair of a small swarm at once)
share, so both give the same floats.
"""

from __future__ import annotations

import numpy as np

from swarmrt.core.grid import grown


def ray_circle_entry(mx, my, ux, uy, clearance):
    """Distance along unit rays to where they enter circles, from origins offset (mx, my) from
    the centres, clearance = mx² + my² - radius²; inf if missed or the origin is inside (or the
    clearance is nan)."""
    along = mx * ux + my * uy
    discriminant = along * along - clearance
    entry = -along - np.sqrt(np.maximum(discriminant, 0.0))
    return np.where((discriminant >= 0.0) & (entry >= 0.0), entry, np.inf)


def disc_in_reach(centre_sq, radius, max_range: float):
    """Whether a disc whose centre is sqrt(centre_sq) from a ray's origin can be hit within
    max_range: not if that centre is farther than max_range + radius (with the grid's slack).
    One test per disc spares the work per ray."""
    reach = grown(max_range + radius, 0.0)
    return centre_sq <= reach * reach


def hidden(candidate, values, rays: int) -> np.ndarray:
    """(K, N * rays): values per origin (N, 1) or per pair (N, K), laid out by candidate (rows)
    and ray (columns), nan where the pair is no candidate: nan fails every hit test."""
    return np.where(candidate, values, np.nan).T.repeat(rays, axis=1)


def disc_hits(ox, oy, ray_ox, ray_oy, ux, uy, cx, cy, radius, candidate, own, max_range: float):
    """(N * R,) nearest entry into the discs (K,) in reach that `candidate` (N, K) allows (all if
    None) but origin n's own disc own[n], of the rays (flat, R per origin (N, 1), each from
    (ray_ox, ray_oy)), every pair at once; inf if none."""
    dx = cx - ox
    dy = cy - oy
    centre_sq = dx * dx + dy * dy  # as mx² + my²: dx = -mx exactly
    near = disc_in_reach(centre_sq, radius, max_range)
    if candidate is not None:
        near &= candidate
    if own is not None:
        near[np.arange(len(near)), own] = False
    used = near.any(axis=0).nonzero()[0]
    if not len(used):
        return np.inf
    radius = radius[used] if np.ndim(radius) else radius
    clearance = hidden(near[:, used], centre_sq[:, used] - radius * radius, len(ray_ox) // len(ox))
    return ray_circle_entry(ray_ox - cx[used, None], ray_oy - cy[used, None], ux, uy, clearance).min(axis=0)


def ray_segment_entry(ox, oy, ux, uy, ax, ay, bx, by):
    """Distance along unit rays from origins to segments a→b, elementwise; inf if missed."""
    ex = bx - ax
    ey = by - ay
    wx = ax - ox
    wy = ay - oy
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # Rays parallel to a segment divide by zero (or nearly: overflow); inf/nan fail the tests below.
        cross = ux * ey - uy * ex
        along_ray = (wx * ey - wy * ex) / cross
        along_segment = (wx * uy - wy * ux) / cross
        hit = (along_ray >= 0.0) & (along_segment >= 0.0) & (along_segment <= 1.0)
    return np.where(hit, along_ray, np.inf)
