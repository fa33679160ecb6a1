"""Guide frames: a frame at every sample along every guide that travels with the guide.

The frame at a guide's root is fixed to the scalp: it is the guide's rest root frame
(first-segment tangent, a normal, a binormal) carried by the rotation of the scalp
around the root, which two connectivity neighbours' roots give. So it sees rotation
about the guide's own axis, and a guide bending at its root does not swing the render
roots around it.

Up the guide, the frames are carried *relative to the rest pose* (`RestFrames`): each
sample's frame is its rest frame turned by a rotation Q_j, and Q_j is Q_{j-1} followed by
the minimal rotation from where Q_{j-1} puts the sample's rest segment to where that
segment is now (Q_0: the root frame's rotation from rest). The rotation-minimizing frame
of the current curve alone (the rest frames themselves, `transport`) is undefined where
a segment turns back on the one before (cos -> -1) and spins as the plane of a sharp
bend swings; carried from rest, a bend or fold the guide already has at rest costs
nothing, and only a segment turning ~180 degrees away from its rest direction *relative
to its neighbour*, within one sample, is ill-conditioned (docs/overview.md, "Transfer").
A segment squashed far below its rest length (a guide pushed against a collider, or pulled
unevenly toward its clump curve) has a direction its short length barely defines, which can
swing tens of degrees a frame while the guide hardly moves; carried through it by minimal
rotations, the frames above it twist about the guide. Below SHORT x its rest length the
segment is read together with the predicted tangent (scaled by up to SPAN x its rest length,
smoothly in the length), so it turns the frames only by as much as its length can say.
Everything is built from differences and dot products of this frame's points, so a rigid
motion of the groom moves every frame by it, and the rest pose gives the rest frames.

The frames are carried along the guides as simulated; a clump pull moves only their origins
(interpolation.Transfer.table), so a pull that folds a guide back on itself turns no frame. With an
animated scalp the root frames come from the skin (kernels.skin) instead of scalp_frames.
"""

import numpy as np
from numba import njit, prange

from .geometry import normalize

TABLE_ROWS = 12  # origin (3), tangent (3), normal (3), binormal (3)
SHORT = 0.5  # a segment shorter than this fraction of its rest length ...
SPAN = 0.5   # ... has the prediction, up to this fraction of its rest length, added to it (guide_table)


def scalp_neighbors(roots, triangles):
    """Per guide, the two other corners of its best-shaped incident triangle.

    roots (G, 3), triangles (T, 3) -> (G, 2) int64 guide indices, -1 for a guide in no triangle.
    """
    out = np.full((len(roots), 2), -1, dtype=np.int64)
    if len(triangles) == 0:
        return out
    tri = np.asarray(triangles, dtype=np.int64)
    corner = tri.ravel()
    others = np.stack([tri[:, [1, 2]], tri[:, [2, 0]], tri[:, [0, 1]]], axis=1).reshape(-1, 2)
    e1 = normalize(roots[others[:, 0]] - roots[corner])
    e2 = normalize(roots[others[:, 1]] - roots[corner])
    quality = np.linalg.norm(np.cross(e1, e2), axis=1)  # sine of the angle at the corner
    order = np.lexsort((quality, corner))
    last = np.r_[corner[order][1:] != corner[order][:-1], True]
    out[corner[order][last]] = others[order][last]
    return out


def scalp_frames(roots, neighbors, local=None, root_index=None):
    """Orthonormal frames (columns) of the scalp at each root, optionally times a local frame.

    roots (P, 3) points holding the roots (root_index (G,) int64 picks them; None: every row is
    a root), neighbors (G, 2), local (G, 3, 3) or None -> (G, 3, 3) float64 S or S @ local.
    S is identity for guides without neighbours (they then do not follow rotations of the groom).
    Compiled (numba, parallel over guides).
    """
    roots = np.ascontiguousarray(roots, dtype=np.float64)
    if root_index is None:
        root_index = np.arange(len(neighbors), dtype=np.int64)
    local = np.zeros((0, 3, 3)) if local is None else np.ascontiguousarray(local, dtype=np.float64)
    out = np.empty((len(neighbors), 3, 3))
    _scalp_frames(roots, np.ascontiguousarray(root_index, dtype=np.int64),
                  np.ascontiguousarray(neighbors, dtype=np.int64), local, out)
    return out


@njit(cache=True, nogil=True, inline="always")
def _unit(x, y, z, eps):
    """(x, y, z) / max(|(x, y, z)|, eps), as geometry.normalize."""
    n = max(np.sqrt(x * x + y * y + z * z), eps)
    return x / n, y / n, z / n


@njit(cache=True, nogil=True, parallel=True)
def _scalp_frames(points, root_index, neighbors, local, out):
    """See scalp_frames: out (G, 3, 3) = S (or S @ local when local has G rows)."""
    G = neighbors.shape[0]
    has_local = local.shape[0] == G
    for g in prange(G):
        s = np.eye(3)
        if neighbors[g, 0] >= 0 and neighbors[g, 1] >= 0:
            r = root_index[g]
            a, b = root_index[neighbors[g, 0]], root_index[neighbors[g, 1]]
            e1x, e1y, e1z = points[a, 0] - points[r, 0], points[a, 1] - points[r, 1], points[a, 2] - points[r, 2]
            e2x, e2y, e2z = points[b, 0] - points[r, 0], points[b, 1] - points[r, 1], points[b, 2] - points[r, 2]
            xx, xy, xz = _unit(e1x, e1y, e1z, 1e-12)
            zx, zy, zz = _unit(e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x, 1e-12)
            s[0, 0], s[1, 0], s[2, 0] = xx, xy, xz
            s[0, 1], s[1, 1], s[2, 1] = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
            s[0, 2], s[1, 2], s[2, 2] = zx, zy, zz
        if has_local:
            for i in range(3):
                for j in range(3):
                    out[g, i, j] = s[i, 0] * local[g, 0, j] + s[i, 1] * local[g, 1, j] + s[i, 2] * local[g, 2, j]
        else:
            out[g] = s


def rest_root_frames(rest_tangents, rest_scalp):
    """Rest root frames in scalp coordinates.

    rest_tangents (G, 3) unit first-segment directions, rest_scalp (G, 3, 3) -> (G, 3, 3)
    S^T F where F = [tangent, normal, binormal] with the normal from the scalp axis least
    aligned with the tangent. Multiply by this frame's scalp frames to get the root frames.
    """
    t = rest_tangents
    dots = np.abs(np.einsum("gi,gia->ga", t, rest_scalp))
    axis = np.take_along_axis(rest_scalp, np.argmin(dots, axis=1)[:, None, None], axis=2)[..., 0]
    n = normalize(axis - (axis * t).sum(axis=1, keepdims=True) * t)
    frame = np.stack([t, n, np.cross(t, n)], axis=2)
    return np.einsum("gia,gib->gab", rest_scalp, frame)


def _min_rotate(v, a, b):
    """Apply, per row, the minimal rotation taking unit a to unit b to v: (..., 3) each (broadcast)."""
    c = (a * b).sum(axis=-1, keepdims=True)
    s = a + b
    return v - s * ((s * v).sum(axis=-1, keepdims=True) / np.maximum(1.0 + c, 1e-12)) + 2.0 * b * (a * v).sum(
        axis=-1, keepdims=True)


def _segment_directions(samples, first):
    """samples (G, M, 3), first (G, 3) unit -> (G, M, 3) unit direction of the segment arriving at each
    sample; sample 0 and zero-length segments take the previous direction (first at the root)."""
    seg = samples[:, 1:] - samples[:, :-1]
    length = np.linalg.norm(seg, axis=2, keepdims=True)
    out = np.empty_like(samples)
    out[:, 0] = first
    for j in range(1, samples.shape[1]):
        out[:, j] = np.where(length[:, j - 1] > 0, seg[:, j - 1] / np.maximum(length[:, j - 1], 1e-300), out[:, j - 1])
    return out


def transport(samples, root_frames):
    """Rotation-minimizing frames of the curves as they are: samples (G, M, 3), root_frames (G, 3, 3)
    (columns tangent, normal, binormal) -> (tangents (G, M, 3), normals (G, M, 3)).

    Each sample's frame is the previous one turned by the minimal rotation between consecutive
    segment directions. Used once, on the rest pose (`rest_frames`).
    """
    samples = np.asarray(samples, dtype=np.float64)
    tan = _segment_directions(samples, root_frames[:, :, 0])
    nrm = np.empty_like(samples)
    nrm[:, 0] = root_frames[:, :, 1]
    for j in range(1, samples.shape[1]):
        n = _min_rotate(nrm[:, j - 1], tan[:, j - 1], tan[:, j])
        t = tan[:, j]
        nrm[:, j] = normalize(n - (n * t).sum(axis=1, keepdims=True) * t)
    return tan, nrm


class RestFrames:
    """The guides' rest frames, which this frame's frames are carried from.

    samples (G, M, 3) the rest guides at the parameter grid, root_frames (G, 3, 3) their rest root
    frames. Holds frames (G, M, 3, 3) float64 (columns tangent, normal, binormal: the
    rotation-minimizing frames of the rest curves) and steps (G, M, 3, 2): sample j's rest tangent
    and normal in sample j-1's rest frame (row 0 unused).
    """

    def __init__(self, samples, root_frames):
        samples = np.asarray(samples, dtype=np.float64)
        tan, nrm = transport(samples, np.asarray(root_frames, dtype=np.float64))
        self.frames = np.stack([tan, nrm, np.cross(tan, nrm)], axis=3)
        self.steps = np.zeros(tan.shape + (2,))
        self.steps[:, 1:] = np.einsum("gmai,gmak->gmik", self.frames[:, :-1], self.frames[:, 1:, :, :2])
        self.lengths = np.zeros(tan.shape[:2])
        self.lengths[:, 1:] = np.linalg.norm(samples[:, 1:] - samples[:, :-1], axis=2)


def guide_table(samples, root_frames, rest, out_dtype=None):
    """Origins and frames along the guides.

    samples (G, M, 3) guide points at the parameter grid, root_frames (G, 3, 3) this
    frame's root frames (columns tangent, normal, binormal), rest: the guides' `RestFrames` (at
    the rest pose the table holds the rest frames), out_dtype (default float64) ->
    table (12, G * M): rows 0-2 origin, 3-5 tangent, 6-8 normal, 9-11 binormal;
    column g * M + j is guide g at grid sample j. The tangent is the direction of the segment
    arriving at the sample (the root frame's at the root), unless the segment is squashed (below).

    Carried from rest: sample j's frame is predicted as frame j-1 times the rest step from j-1 to
    j (that is, Q_{j-1} times its rest frame), then turned by the minimal rotation from the
    predicted tangent p to the segment's direction. A segment s shorter than SHORT x its rest
    length L is read as s + k p, k = SPAN L (1 - x^2)^3 with x = |s| / (SHORT L) (C2 in |s|, 0 from
    x = 1 up, so longer segments and the rest pose, where s is along p anyway, are unchanged): at
    length 0 the frame keeps the prediction. Where that direction points (within 1e-9) straight
    back along the prediction there is no minimal rotation; the half turn about the predicted
    normal is used, so the frame is always defined. Compiled (numba, parallel over guides, float64
    arithmetic).
    """
    samples = np.ascontiguousarray(samples, dtype=np.float64)
    root_frames = np.ascontiguousarray(root_frames, dtype=np.float64)
    G, M, _ = samples.shape
    table = np.empty((TABLE_ROWS, G * M), dtype=np.float64 if out_dtype is None else out_dtype)
    _carried_table(samples, root_frames, np.ascontiguousarray(rest.steps, dtype=np.float64),
                   np.ascontiguousarray(rest.lengths, dtype=np.float64), SHORT, SPAN, table)
    return table


@njit(cache=True, nogil=True, parallel=True)
def _carried_table(samples, root_frames, steps, lengths, short, span, table):
    """The carried-from-rest table (see guide_table), computed in float64 and stored in table's dtype.

    samples (G, M, 3), root_frames (G, 3, 3), steps (G, M, 3, 2) and lengths (G, M) (RestFrames),
    short, span (SHORT, SPAN), table (12, G*M)."""
    G, M = samples.shape[0], samples.shape[1]
    for g in prange(G):
        prev = np.empty((3, 3))
        prev[:, :] = root_frames[g]
        d = np.empty(3)
        d[:] = root_frames[g, :, 0]  # the direction before the first segment
        for j in range(M):
            col = g * M + j
            if j > 0:
                # Predicted tangent p and normal m: the previous frame times the rest step.
                px = prev[0, 0] * steps[g, j, 0, 0] + prev[0, 1] * steps[g, j, 1, 0] + prev[0, 2] * steps[g, j, 2, 0]
                py = prev[1, 0] * steps[g, j, 0, 0] + prev[1, 1] * steps[g, j, 1, 0] + prev[1, 2] * steps[g, j, 2, 0]
                pz = prev[2, 0] * steps[g, j, 0, 0] + prev[2, 1] * steps[g, j, 1, 0] + prev[2, 2] * steps[g, j, 2, 0]
                mx = prev[0, 0] * steps[g, j, 0, 1] + prev[0, 1] * steps[g, j, 1, 1] + prev[0, 2] * steps[g, j, 2, 1]
                my = prev[1, 0] * steps[g, j, 0, 1] + prev[1, 1] * steps[g, j, 1, 1] + prev[1, 2] * steps[g, j, 2, 1]
                mz = prev[2, 0] * steps[g, j, 0, 1] + prev[2, 1] * steps[g, j, 1, 1] + prev[2, 2] * steps[g, j, 2, 1]
                px, py, pz = _unit(px, py, pz, 1e-12)
                # The segment, plus the prediction scaled by a length that grows from 0 (at or above
                # short x its rest length) to span x its rest length (at length 0): a segment much
                # shorter than at rest turns the frame only by as much as its length can say.
                sx = samples[g, j, 0] - samples[g, j - 1, 0]
                sy = samples[g, j, 1] - samples[g, j - 1, 1]
                sz = samples[g, j, 2] - samples[g, j - 1, 2]
                rest = lengths[g, j]
                if rest > 0:
                    x = np.sqrt(sx * sx + sy * sy + sz * sz) / (short * rest)
                    if x < 1.0:
                        k = span * rest * (1.0 - x * x) ** 3
                        sx, sy, sz = sx + k * px, sy + k * py, sz + k * pz
                length = np.sqrt(sx * sx + sy * sy + sz * sz)
                if length > 0:  # a zero-length segment (at rest too) keeps the previous direction
                    d[0], d[1], d[2] = sx / length, sy / length, sz / length
                c = px * d[0] + py * d[1] + pz * d[2]
                if c < -1.0 + 1e-9:  # straight back: the half turn about m keeps m
                    nx, ny, nz = mx, my, mz
                else:  # the minimal rotation taking p to d, applied to m
                    ax, ay, az = px + d[0], py + d[1], pz + d[2]
                    k = (ax * mx + ay * my + az * mz) / max(1.0 + c, 1e-12)
                    pm = 2.0 * (px * mx + py * my + pz * mz)
                    nx, ny, nz = mx - ax * k + d[0] * pm, my - ay * k + d[1] * pm, mz - az * k + d[2] * pm
                nd = nx * d[0] + ny * d[1] + nz * d[2]
                nx, ny, nz = _unit(nx - nd * d[0], ny - nd * d[1], nz - nd * d[2], 1e-12)
                prev[0, 0], prev[1, 0], prev[2, 0] = d[0], d[1], d[2]
                prev[0, 1], prev[1, 1], prev[2, 1] = nx, ny, nz
                prev[0, 2] = d[1] * nz - d[2] * ny
                prev[1, 2] = d[2] * nx - d[0] * nz
                prev[2, 2] = d[0] * ny - d[1] * nx
            for i in range(3):
                table[i, col] = samples[g, j, i]
                table[3 + i, col] = prev[i, 0]
                table[6 + i, col] = prev[i, 1]
                table[9 + i, col] = prev[i, 2]
