"""Skin attachment: render roots and root frames from a deforming scalp (DESIGN.md, "Skin attachment").

Bound once at rest: each root (render or guide) to its nearest point of the scalp mesh, as three
scalp vertices and barycentric weights (`bind`). Each frame the skin at that point gives
- its position: the weighted sum of the three vertices now;
- its frame (`surface`): the normal, the weighted sum of the smooth (area-weighted) vertex normals;
  the tangent, the bound triangle's first edge (vertex 1 - vertex 0) made orthogonal to the normal
  (a tangent carried with the skin from rest); the binormal, their cross product.
Only the skin's rotation since rest is used, A = S_now S_rest^T, so any orthonormal frame choice
that moves with the surface gives the same result, and a rigid motion of the skin gives A = that
rotation exactly.

Guides' root frames are their rest root frames turned by A at their roots, then turned minimally
onto the guide's own first segment (`Skin.at`): the skin gives their twist, so a guide whose
neighbours bend does not turn with them, and the frames carried up a guide start without a swing. A render hair carried by its guides as
usual is then corrected near its root (`attach`): the rigid motion taking the guides' carry at the
root (the guide-carried root point and the rotation, since rest, of the hair's bary-weighted guide
root frames) onto the skin's (the skin point, plus the root's rest offset from it turned by A, and
A) is applied with weight w(u) = 1 - smootherstep(u / BLEND) along the normalized arc length u: at
the root (w = 1, w' = w'' = 0) the hair sits exactly on the skin and leaves it along the skin's
frame; from u = BLEND up it is the guides' carry unchanged, C2 in between (no kink). When skin and
guides move together rigidly the correction is the identity. Arrays in, arrays out; never pxr.
"""

import numpy as np
from numba import njit, prange

from . import binding
from .frames import _min_rotate
from .geometry import normalize

BLEND = 1.0  # the fraction of a hair's length over which the skin's frame hands over to the guides'


def vertex_normals(vertices, triangles):
    """vertices (V, 3), triangles (T, 3) int -> (V, 3) float64 unit smooth normals (the sum of the
    incident triangles' area-weighted normals; a vertex in no triangle gets a zero vector)."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    face = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, tri[:, k], face)
    return normalize(out)


def bind(points, vertices, triangles):
    """points (R, 3) roots at rest, the scalp at rest: vertices (V, 3), triangles (T, 3) ->
    (corners (R, 3) int32 the bound triangle's vertex indices, bary (R, 3) float32, what
    primvars:hair:binding:scalpWeights stores; `Skin` renormalizes them in float64)."""
    tri, bary = binding.nearest_triangle(points, vertices, triangles)
    return np.asarray(triangles, dtype=np.int64)[tri].astype(np.int32), bary.astype(np.float32)


def surface(vertices, normals, corners, bary):
    """The skin at bound points: vertices, normals (V, 3), corners (R, 3) int, bary (R, 3) ->
    (points (R, 3), frames (R, 3, 3) float64, columns tangent, normal, binormal)."""
    c = np.asarray(corners, dtype=np.int64)
    w = np.asarray(bary, dtype=np.float64)[:, :, None]
    v = np.asarray(vertices, dtype=np.float64)
    points = (v[c] * w).sum(axis=1)
    n = normalize((np.asarray(normals, dtype=np.float64)[c] * w).sum(axis=1))
    e = v[c[:, 1]] - v[c[:, 0]]
    t = normalize(e - (e * n).sum(axis=1, keepdims=True) * n)
    return points, np.stack([t, n, np.cross(t, n)], axis=2)


def orthonormal(m):
    """(R, 3, 3) -> (R, 3, 3) Gram-Schmidt of the columns (first column kept in direction): rigidly covariant."""
    t = normalize(m[:, :, 0])
    n = m[:, :, 1] - (m[:, :, 1] * t).sum(axis=1, keepdims=True) * t
    n = normalize(n)
    return np.stack([t, n, np.cross(t, n)], axis=2)


class Skin:
    """The skin binding of one render prim, at rest; then this frame's skin.

    rest_vertices (V, 3), triangles (T, 3): the scalp at rest (in the render prim's space);
    corners, bary (H, 3): the render roots' binding (`bind`); roots (H, 3) the rest roots;
    guide_roots (G, 3) and guide_frames (G, 3, 3) the guides' rest roots and root frames;
    hair_guides (H, 3) int, hair_bary (H, 3): each hair's guides and barycentric weights.
    """

    def __init__(self, rest_vertices, triangles, corners, bary, roots, guide_roots, guide_frames, hair_guides,
                 hair_bary):
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.n_vertices = len(rest_vertices)
        self.corners = np.asarray(corners, dtype=np.int64)
        self.bary = np.asarray(bary, dtype=np.float64)
        self.bary /= self.bary.sum(axis=1, keepdims=True)  # float32 weights sum to 1 only within 1e-7
        self.guide_corners, guide_bary = bind(guide_roots, rest_vertices, triangles)
        self.guide_bary = guide_bary / guide_bary.sum(axis=1, keepdims=True, dtype=np.float64)
        self.hair_guides = np.asarray(hair_guides, dtype=np.int64)
        self.hair_bary = np.asarray(hair_bary, dtype=np.float64)[:, :, None, None]
        normals = vertex_normals(rest_vertices, self.triangles)
        at, self.rest_frames = surface(rest_vertices, normals, self.corners, self.bary)
        # each root's rest offset from its skin point, in the skin's rest frame (0 for roots on the skin)
        self.local = np.einsum("hai,ha->hi", self.rest_frames, np.asarray(roots, dtype=np.float64) - at)
        _, guide_skin = surface(rest_vertices, normals, self.guide_corners, self.guide_bary)
        self.guide_local = np.einsum("gai,gaj->gij", guide_skin, np.asarray(guide_frames, dtype=np.float64))
        self.carry_rest = self._carried(np.asarray(guide_frames, dtype=np.float64))

    def _carried(self, guide_frames):
        """(H, 3, 3) the hairs' bary-weighted guide root frames, orthonormalized."""
        return orthonormal((guide_frames[self.hair_guides] * self.hair_bary).sum(axis=1))

    def at(self, vertices, guide_tangents):
        """vertices (V, 3) the scalp this frame, guide_tangents (G, 3) unit the guides' first-segment
        directions this frame -> (guide_frames (G, 3, 3) the guides' root frames, roots (H, 3) where
        the skin puts the render roots, turn (H, 3, 3) the rotation taking the guides' carry at each
        root onto the skin's: A (R_g R_g,rest^T)^T, R_g the hair's carried guide root frame)."""
        normals = vertex_normals(vertices, self.triangles)
        _, frames = surface(vertices, normals, self.guide_corners, self.guide_bary)
        guide_frames = frames @ self.guide_local
        # turned minimally onto the guide's own first segment: the skin gives the twist about it, so the
        # frames carried up the guide start without a swing at the first segment
        t = np.ascontiguousarray(guide_frames[:, :, 0])
        guide_frames = np.stack([_min_rotate(guide_frames[:, :, c], t, guide_tangents) for c in range(3)], axis=2)
        points, frames = surface(vertices, normals, self.corners, self.bary)
        roots = points + np.einsum("hia,ha->hi", frames, self.local)
        skin_turn = frames @ self.rest_frames.transpose(0, 2, 1)
        carried = self._carried(guide_frames)
        return guide_frames, roots, skin_turn @ self.carry_rest @ carried.transpose(0, 2, 1)


def attach(points, counts, u, roots, turn, blend=BLEND):
    """Move render hairs' root parts onto the skin, in place.

    points (N, 3) float32 the guides' carry this frame, counts (H,), u (N,) float32 normalized arc
    length, roots (H, 3) the skin's roots, turn (H, 3, 3) (Skin.at) -> points, CV n of hair h at
    p + w (roots_h + turn_h (p - p_root) - p), w = 1 - smootherstep(u / blend). Compiled (numba,
    parallel over hairs, float64 arithmetic)."""
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    _attach(points, starts, np.asarray(counts, dtype=np.int64), np.ascontiguousarray(u, dtype=np.float32),
            np.ascontiguousarray(roots, dtype=np.float64), np.ascontiguousarray(turn, dtype=np.float64),
            1.0 / blend)
    return points


@njit(cache=True, nogil=True, parallel=True)
def _attach(points, starts, counts, u, roots, turn, inv_blend):
    for h in prange(len(starts)):
        s = starts[h]
        p0x, p0y, p0z = float(points[s, 0]), float(points[s, 1]), float(points[s, 2])
        for n in range(s, s + counts[h]):
            x = u[n] * inv_blend
            if x >= 1.0:
                continue
            w = 1.0 - x * x * x * (x * (6.0 * x - 15.0) + 10.0)
            dx, dy, dz = points[n, 0] - p0x, points[n, 1] - p0y, points[n, 2] - p0z
            for i in range(3):
                q = roots[h, i] + turn[h, i, 0] * dx + turn[h, i, 1] * dy + turn[h, i, 2] * dz
                points[n, i] = points[n, i] + w * (q - points[n, i])
