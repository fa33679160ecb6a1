"""Art-directed clumping: guides pulled toward their clump curve, per frame.

A guide CV at normalized arc length u is moved toward its clump curve's point at
the same u by pull(u) = clumpValue * u^clumpFalloff (0^0 = 1): with a positive
falloff roots stay put and tips converge; value 1, falloff 0 puts the guide onto
the clump curve. Clump curves themselves do not move.
"""

import numpy as np

from . import curves


def targets(target_curve, guide_u, guide_counts):
    """Where each pulled guide CV looks on its clump curve.

    target_curve (Pg,) int clump curve (guide index) per guide CV, -1 for none; guide_u (Pg,),
    guide_counts (G,) -> (cvs (Q,) pulled CV indices, i0 (Q,), t (Q,)) for curves.lerp.
    """
    cvs = np.flatnonzero(np.asarray(target_curve) >= 0)
    i0, t = curves.lerp_indices(guide_u, guide_counts, np.asarray(target_curve)[cvs], guide_u[cvs])
    return cvs, i0, t


def amounts(value, falloff, u):
    """value, falloff, u (Q,) -> (Q,) pull = value * u^falloff, with 0^0 = 1."""
    return np.asarray(value, dtype=np.float64) * np.power(np.asarray(u, dtype=np.float64), falloff)


def pull(points, cvs, i0, t, amount):
    """points (Pg, 3) guides this frame -> (Pg, 3) with CVs `cvs` moved by `amount` toward lerp(points, i0, t)."""
    out = np.array(points, dtype=np.float64)
    target = curves.lerp(out, i0, t)  # clump curves are never pulled, so reading `out` is reading the input
    out[cvs] += amount[:, None] * (target - out[cvs])
    return out
