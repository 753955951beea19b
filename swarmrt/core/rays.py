"""Ray intersection arithmetic, broadcasting over any layout of (ray, disc or segment) pairs:
what the sparse ray cast (flat pairs a grid proposes) and the dense one (every candidate
against every ray of a small swarm) share, so both give the same floats.
"""

from __future__ import annotations

import numpy as np

from swarmrt.core.grid import grown


def ray_circle_entry(dx, dy, ux, uy, clearance):
    """Distance along unit rays to where they enter circles whose centres are offset (dx, dy)
    from the origins, clearance = dx² + dy² - radius²; inf if missed or the origin is inside
    (or the clearance is nan).

    `toward` is minus the origin's offset along the ray, exactly (negation is exact), so the
    entry toward - sqrt(toward² - clearance) is the textbook -along - sqrt(along² - clearance)
    to the bit; a negative discriminant's sqrt is nan, which fails the test as a miss should.
    """
    toward = dx * ux + dy * uy
    with np.errstate(invalid="ignore"):
        entry = toward - np.sqrt(toward * toward - clearance)
    return np.where(entry >= 0.0, entry, np.inf)


def disc_reach_sq(radius, max_range: float):
    """Squared centre distance beyond which a disc can not be hit within max_range (with the
    grid's slack): one test per disc spares the work per ray."""
    reach = grown(max_range + radius, 0.0)
    return reach * reach


def ray_segment_entry(wx, wy, ux, uy, ex, ey):
    """Distance along unit rays to segments a→a + (ex, ey), from origins at a - (wx, wy),
    elementwise; inf if missed (or wx is nan)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # Rays parallel to a segment divide by zero (or nearly: overflow); inf/nan fail the tests below.
        cross = ux * ey - uy * ex
        along_ray = (wx * ey - wy * ex) / cross
        along_segment = (wx * uy - wy * ux) / cross
        # Both along the ray and the segment (nan in either fails), and not past its end.
        hit = (np.minimum(along_ray, along_segment) >= 0.0) & (along_segment <= 1.0)
    return np.where(hit, along_ray, np.inf)
