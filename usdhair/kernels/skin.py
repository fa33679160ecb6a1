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
onto the guide's own first segment (`Skin.guide_frames`): the skin gives their twist, so a guide whose
neighbours bend does not turn with them, and the frames carried up a guide start without a swing. A render hair carried by its guides as
usual is then corrected near its root (`attach`): the rigid motion taking the guides' carry at the
root (the guide-carried root point and the rotation, since rest, of the hair's bary-weighted guide
root frames) onto the skin's (the skin point, plus the root's rest offset from it turned by A, and
A), then turned minimally so that the carry's first segment points along F d (`deformation`: F the
skin's deformation gradient at the root, its stretch and shear in its plane with its normal kept
normal, as a thin shell's; d the rest first segment: the skinned rest hair, docs/explanation/skin.md),
is applied with weight w(u) = 1 - smootherstep(u / BLEND) along the normalized arc length u: at
the root (w = 1, w' = w'' = 0) the hair sits exactly on the skin and leaves it along F d; from
u = BLEND up it is the guides' carry unchanged, C2 in between (no kink). When skin and guides move
together rigidly the correction is the identity. Arrays in, arrays out; never pxr.
Per frame: vertex_normals, Skin.guide_frames (before the guide table), Skin.deformation, Skin.attach
(after the carry).
"""

import numpy as np
from numba import njit, prange

from . import binding
from .frames import _min_rotate, _unit

BLEND = 1.0  # the fraction of a hair's length over which the skin's frame hands over to the guides'


def vertex_normals(vertices, triangles):
    """vertices (V, 3), triangles (T, 3) int -> (V, 3) float64 unit smooth normals (the sum of the
    incident triangles' area-weighted normals; a vertex in no triangle gets a zero vector). Compiled."""
    out = np.zeros((len(vertices), 3))
    _vertex_normals(np.ascontiguousarray(vertices, dtype=np.float64),
                    np.ascontiguousarray(triangles, dtype=np.int64), out)
    return out


@njit(cache=True, nogil=True)
def _vertex_normals(v, tri, out):
    for k in range(tri.shape[0]):
        a, b, c = tri[k, 0], tri[k, 1], tri[k, 2]
        e1x, e1y, e1z = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        e2x, e2y, e2z = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        for i in (a, b, c):
            out[i, 0] += nx
            out[i, 1] += ny
            out[i, 2] += nz
    for i in range(out.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _unit(out[i, 0], out[i, 1], out[i, 2], 1e-300)


def bind(points, vertices, triangles):
    """points (R, 3) roots at rest, the scalp at rest: vertices (V, 3), triangles (T, 3) ->
    (corners (R, 3) int32 the bound triangle's vertex indices, bary (R, 3) float32, what
    primvars:hair:binding:scalpWeights stores; `Skin` renormalizes them in float64)."""
    tri, bary = binding.nearest_triangle(points, vertices, triangles)
    return np.asarray(triangles, dtype=np.int64)[tri].astype(np.int32), bary.astype(np.float32)


@njit(cache=True, nogil=True, inline="always")
def _frame_at(v, normals, corners, bary, h, S):
    """The skin at bound point h: its frame into S (3, 3) (columns tangent, normal, binormal) -> its position."""
    c0, c1, c2 = corners[h, 0], corners[h, 1], corners[h, 2]
    b0, b1, b2 = bary[h, 0], bary[h, 1], bary[h, 2]
    px = b0 * v[c0, 0] + b1 * v[c1, 0] + b2 * v[c2, 0]
    py = b0 * v[c0, 1] + b1 * v[c1, 1] + b2 * v[c2, 1]
    pz = b0 * v[c0, 2] + b1 * v[c1, 2] + b2 * v[c2, 2]
    nx, ny, nz = _unit(b0 * normals[c0, 0] + b1 * normals[c1, 0] + b2 * normals[c2, 0],
                       b0 * normals[c0, 1] + b1 * normals[c1, 1] + b2 * normals[c2, 1],
                       b0 * normals[c0, 2] + b1 * normals[c1, 2] + b2 * normals[c2, 2], 1e-12)
    ex, ey, ez = v[c1, 0] - v[c0, 0], v[c1, 1] - v[c0, 1], v[c1, 2] - v[c0, 2]
    d = ex * nx + ey * ny + ez * nz
    tx, ty, tz = _unit(ex - d * nx, ey - d * ny, ez - d * nz, 1e-12)
    S[0, 0], S[1, 0], S[2, 0] = tx, ty, tz
    S[0, 1], S[1, 1], S[2, 1] = nx, ny, nz
    S[0, 2], S[1, 2], S[2, 2] = ty * nz - tz * ny, tz * nx - tx * nz, tx * ny - ty * nx
    return px, py, pz


@njit(cache=True, nogil=True)
def _surface(v, normals, corners, bary, points, frames):
    for h in range(corners.shape[0]):
        points[h, 0], points[h, 1], points[h, 2] = _frame_at(v, normals, corners, bary, h, frames[h])


def surface(vertices, normals, corners, bary):
    """The skin at bound points: vertices, normals (V, 3), corners (R, 3) int, bary (R, 3) ->
    (points (R, 3), frames (R, 3, 3) float64, columns tangent, normal, binormal). Compiled (serial: per
    frame it runs on the guides only; the render roots' frames are made inside `Skin.attach`)."""
    points, frames = np.empty((len(corners), 3)), np.empty((len(corners), 3, 3))
    _surface(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(normals, dtype=np.float64),
             np.ascontiguousarray(corners, dtype=np.int64), np.ascontiguousarray(bary, dtype=np.float64), points,
             frames)
    return points, frames


@njit(cache=True, nogil=True, inline="always")
def _carried_at(guide_frames, hair_guides, hair_bary, h, C):
    """Hair h's bary-weighted guide root frames, Gram-Schmidt orthonormalized (first column kept in
    direction: rigidly covariant), into C (3, 3)."""
    for i in range(3):
        for j in range(2):
            C[i, j] = (hair_bary[h, 0] * guide_frames[hair_guides[h, 0], i, j]
                       + hair_bary[h, 1] * guide_frames[hair_guides[h, 1], i, j]
                       + hair_bary[h, 2] * guide_frames[hair_guides[h, 2], i, j])
    tx, ty, tz = _unit(C[0, 0], C[1, 0], C[2, 0], 1e-12)
    d = C[0, 1] * tx + C[1, 1] * ty + C[2, 1] * tz
    nx, ny, nz = _unit(C[0, 1] - d * tx, C[1, 1] - d * ty, C[2, 1] - d * tz, 1e-12)
    C[0, 0], C[1, 0], C[2, 0] = tx, ty, tz
    C[0, 1], C[1, 1], C[2, 1] = nx, ny, nz
    C[0, 2], C[1, 2], C[2, 2] = ty * nz - tz * ny, tz * nx - tx * nz, tx * ny - ty * nx


@njit(cache=True, nogil=True)
def _carried(guide_frames, hair_guides, hair_bary, out):
    for h in range(hair_guides.shape[0]):
        _carried_at(guide_frames, hair_guides, hair_bary, h, out[h])


def rest_basis(vertices, triangles):
    """What `deformation` needs of the scalp at rest: vertices (V, 3), triangles (T, 3) ->
    (inverse (T, 3, 3) float64 of each triangle's rest basis [edge 1, edge 2, unit normal] (columns),
    area (T,) its rest area, the weight of its F in its corners' average; a degenerate triangle gets 0
    and the identity)."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    e1, e2 = v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]]
    n = np.cross(e1, e2)
    twice = np.linalg.norm(n, axis=1)
    ok = twice > 1e-12 * np.maximum((e1 * e1).sum(axis=1) + (e2 * e2).sum(axis=1), 1e-300)
    basis = np.tile(np.eye(3), (len(tri), 1, 1))
    basis[ok] = np.stack([e1[ok], e2[ok], n[ok] / twice[ok, None]], axis=2)
    return np.ascontiguousarray(np.linalg.inv(basis)), np.where(ok, 0.5 * twice, 0.0)


def deformation(vertices, triangles, inverse, area):
    """The skin's deformation gradient at its vertices: vertices (V, 3) the scalp now, triangles (T, 3),
    inverse and area from `rest_basis` -> (V, 3, 3) float64.

    Per triangle F = [e1' e2' n'] [e1 e2 n]^-1 (rest edges and unit normal to deformed edges and unit
    normal: the skin's stretch and shear in its plane, its normal fibres kept normal and unstretched, as a
    thin shell's), averaged at each vertex over its triangles weighted by their rest area (so F, mixed
    barycentrically at a root, is continuous across triangle edges). A rigid motion gives its rotation.
    Compiled (serial: it scatters into the vertices)."""
    out = np.zeros((len(vertices), 3, 3))
    total = np.zeros(len(vertices))
    _deformation(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(triangles, dtype=np.int64),
                 inverse, area, out, total)
    return out


@njit(cache=True, nogil=True)
def _deformation(v, tri, inverse, area, out, total):
    D = np.empty((3, 3))
    for k in range(tri.shape[0]):
        if area[k] == 0.0:
            continue
        a, b, c = tri[k, 0], tri[k, 1], tri[k, 2]
        for i in range(3):
            D[i, 0] = v[b, i] - v[a, i]
            D[i, 1] = v[c, i] - v[a, i]
        D[0, 2], D[1, 2], D[2, 2] = _unit(D[1, 0] * D[2, 1] - D[2, 0] * D[1, 1], D[2, 0] * D[0, 1] - D[0, 0] * D[2, 1],
                                          D[0, 0] * D[1, 1] - D[1, 0] * D[0, 1], 1e-300)
        for corner in (a, b, c):
            total[corner] += area[k]
            for i in range(3):
                for j in range(3):
                    out[corner, i, j] += area[k] * (D[i, 0] * inverse[k, 0, j] + D[i, 1] * inverse[k, 1, j]
                                                    + D[i, 2] * inverse[k, 2, j])
    for corner in range(out.shape[0]):
        if total[corner] > 0.0:
            for i in range(3):
                for j in range(3):
                    out[corner, i, j] /= total[corner]


class Skin:
    """The skin binding of one render prim, at rest; then this frame's skin.

    rest_vertices (V, 3), triangles (T, 3): the scalp at rest (in the render prim's space);
    corners, bary (H, 3): the render roots' binding (`bind`); roots (H, 3) the rest roots, first (H, 3)
    the rest hairs' first segments; guide_corners, guide_bary (G, 3) the guide roots' binding, guide_frames
    (G, 3, 3) their rest root frames; hair_guides (H, 3) int, hair_bary (H, 3): each hair's guides and
    barycentric weights.
    """

    def __init__(self, rest_vertices, triangles, corners, bary, roots, first, guide_corners, guide_bary,
                 guide_frames, hair_guides, hair_bary):
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self.rest_inverse, self.rest_area = rest_basis(rest_vertices, self.triangles)
        self.first = np.ascontiguousarray(first, dtype=np.float64)
        self.n_vertices = len(rest_vertices)
        self.corners = np.ascontiguousarray(corners, dtype=np.int64)
        self.bary = np.asarray(bary, dtype=np.float64)
        self.bary /= self.bary.sum(axis=1, keepdims=True)  # float32 weights sum to 1 only within 1e-7
        self.guide_corners = np.ascontiguousarray(guide_corners, dtype=np.int64)
        self.guide_bary = guide_bary / guide_bary.sum(axis=1, keepdims=True, dtype=np.float64)
        self.hair_guides = np.ascontiguousarray(hair_guides, dtype=np.int64)
        self.hair_bary = np.ascontiguousarray(hair_bary, dtype=np.float64)
        normals = vertex_normals(rest_vertices, self.triangles)
        at, self.rest_frames = surface(rest_vertices, normals, self.corners, self.bary)
        # each root's rest offset from its skin point, in the skin's rest frame (0 for roots on the skin)
        self.local = np.einsum("hai,ha->hi", self.rest_frames, np.asarray(roots, dtype=np.float64) - at)
        _, guide_skin = surface(rest_vertices, normals, self.guide_corners, self.guide_bary)
        guide_frames = np.ascontiguousarray(guide_frames, dtype=np.float64)
        self.guide_local = np.einsum("gai,gaj->gij", guide_skin, guide_frames)
        self.carry_rest = np.empty((len(self.hair_guides), 3, 3))
        _carried(guide_frames, self.hair_guides, self.hair_bary, self.carry_rest)

    def guide_frames(self, vertices, normals, guide_tangents):
        """The guides' root frames this frame (G, 3, 3): their rest root frames turned by the skin at their
        roots, then minimally onto the guide's own first segment, guide_tangents (G, 3) unit (the skin gives
        the twist about it, so the frames carried up the guide start without a swing)."""
        _, frames = surface(vertices, normals, self.guide_corners, self.guide_bary)
        frames = frames @ self.guide_local
        t = np.ascontiguousarray(frames[:, :, 0])
        return np.stack([_min_rotate(frames[:, :, c], t, guide_tangents) for c in range(3)], axis=2)

    def deformation(self, vertices):
        """The skin's deformation gradient at its vertices this frame, (V, 3, 3) (`deformation`)."""
        return deformation(vertices, self.triangles, self.rest_inverse, self.rest_area)

    def attach(self, points, counts, u, vertices, normals, gradient, guide_frames, blend=BLEND):
        """Move the render hairs' root parts onto the skin this frame, in place (see the module docstring).

        points (N, 3) float32 the guides' carry, counts (H,), u (N,) normalized arc length, vertices and
        normals (V, 3) the scalp this frame, gradient (V, 3, 3) its deformation gradient (`deformation`),
        guide_frames (G, 3, 3) the guides' root frames this frame -> points. CV n of hair h goes to
        p + w (r_h + T_h (p - p_root) - p), w = 1 - smootherstep(u / blend), r_h the skin's root,
        T_h = Q_h A (R_g R_g,rest^T)^T (A the skin's rotation since rest, R_g the hair's carried guide root
        frame, Q_h the minimal rotation taking where the rest of T_h puts the carry's first segment to F_h d_h).
        Compiled (numba, parallel over hairs, float64 arithmetic)."""
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        _attach(points, starts, np.asarray(counts, dtype=np.int64), np.ascontiguousarray(u, dtype=np.float32),
                1.0 / blend, np.ascontiguousarray(vertices, dtype=np.float64), normals, self.corners, self.bary,
                self.rest_frames, self.local, np.ascontiguousarray(guide_frames, dtype=np.float64), self.hair_guides,
                self.hair_bary, self.carry_rest, gradient, self.first)
        return points


@njit(cache=True, nogil=True, inline="always")
def _turn(T, a, b):
    """T (3, 3) <- Q T, Q the minimal rotation taking direction a (3,) to direction b (3,); unchanged when
    either is zero, or when they are opposite (no minimal rotation exists; a carry pointing straight back
    into the skin is left as it is)."""
    ax, ay, az = _unit(a[0], a[1], a[2], 1e-30)
    bx, by, bz = _unit(b[0], b[1], b[2], 1e-30)
    if ax * ax + ay * ay + az * az < 0.5 or bx * bx + by * by + bz * bz < 0.5:
        return
    c = ax * bx + ay * by + az * bz
    if c < -1.0 + 1e-9:
        return
    sx, sy, sz = ax + bx, ay + by, az + bz
    k = 1.0 / (1.0 + c)
    for j in range(3):
        vx, vy, vz = T[0, j], T[1, j], T[2, j]
        sv = (sx * vx + sy * vy + sz * vz) * k
        av = 2.0 * (ax * vx + ay * vy + az * vz)
        T[0, j] = vx - sx * sv + bx * av
        T[1, j] = vy - sy * sv + by * av
        T[2, j] = vz - sz * sv + bz * av


HAIRS = 256  # hairs per block of _attach's parallel loop (its scratch matrices are made once a block)


@njit(cache=True, nogil=True, parallel=True)
def _attach(points, starts, counts, u, inv_blend, v, normals, corners, bary, rest_frames, local, guide_frames,
            hair_guides, hair_bary, carry_rest, gradient, first):
    H = len(starts)
    for block in prange((H + HAIRS - 1) // HAIRS):
        S = np.empty((3, 3))
        C = np.empty((3, 3))
        T = np.empty((3, 3))
        root = np.empty(3)
        target = np.empty(3)
        now = np.empty(3)
        for h in range(block * HAIRS, min(H, (block + 1) * HAIRS)):
            px, py, pz = _frame_at(v, normals, corners, bary, h, S)
            _carried_at(guide_frames, hair_guides, hair_bary, h, C)
            for i in range(3):
                root[i] = S[i, 0] * local[h, 0] + S[i, 1] * local[h, 1] + S[i, 2] * local[h, 2]
            root[0] += px
            root[1] += py
            root[2] += pz
            # T = S R^T X C^T: the skin's turn since rest after undoing the guides' carry's (R: the rest skin
            # frame, X: the rest carry)
            for i in range(3):
                for j in range(3):
                    a = 0.0
                    for k in range(3):
                        sr = S[i, 0] * rest_frames[h, k, 0] + S[i, 1] * rest_frames[h, k, 1] + S[i, 2] * rest_frames[h, k, 2]
                        xc = carry_rest[h, k, 0] * C[j, 0] + carry_rest[h, k, 1] * C[j, 1] + carry_rest[h, k, 2] * C[j, 2]
                        a += sr * xc
                    T[i, j] = a
            s = starts[h]
            p0x, p0y, p0z = float(points[s, 0]), float(points[s, 1]), float(points[s, 2])
            if counts[h] > 1:  # turn T so that the carry's first segment leaves the skin along F d
                c0, c1, c2 = corners[h, 0], corners[h, 1], corners[h, 2]
                dx, dy, dz = points[s + 1, 0] - p0x, points[s + 1, 1] - p0y, points[s + 1, 2] - p0z
                for i in range(3):
                    a = 0.0
                    for j in range(3):
                        a += (bary[h, 0] * gradient[c0, i, j] + bary[h, 1] * gradient[c1, i, j]
                              + bary[h, 2] * gradient[c2, i, j]) * first[h, j]
                    target[i] = a
                    now[i] = T[i, 0] * dx + T[i, 1] * dy + T[i, 2] * dz
                _turn(T, now, target)
            for n in range(s, s + counts[h]):
                x = u[n] * inv_blend
                if x >= 1.0:
                    continue
                w = 1.0 - x * x * x * (x * (6.0 * x - 15.0) + 10.0)
                dx, dy, dz = points[n, 0] - p0x, points[n, 1] - p0y, points[n, 2] - p0z
                for i in range(3):
                    q = root[i] + T[i, 0] * dx + T[i, 1] * dy + T[i, 2] * dz
                    points[n, i] = points[n, i] + w * (q - points[n, i])
