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
Everything is built from differences and dot products of this frame's points, so a rigid
motion of the groom moves every frame by it, and the rest pose gives the rest frames.
"""

import numpy as np

from .geometry import normalize

TABLE_ROWS = 12  # origin (3), tangent (3), normal (3), binormal (3)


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


def scalp_frames(roots, neighbors):
    """roots (G, 3), neighbors (G, 2) -> (G, 3, 3) orthonormal frames (columns) of the scalp at each root.

    Identity for guides without neighbours (they then do not follow rotations of the groom).
    """
    frames = np.broadcast_to(np.eye(3), (len(roots), 3, 3)).copy()
    has = (neighbors >= 0).all(axis=1)
    g = np.flatnonzero(has)
    e1 = roots[neighbors[g, 0]] - roots[g]
    e2 = roots[neighbors[g, 1]] - roots[g]
    x = normalize(e1)
    z = normalize(np.cross(e1, e2))
    frames[g] = np.stack([x, np.cross(z, x), z], axis=2)
    return frames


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
        tan, nrm = transport(samples, np.asarray(root_frames, dtype=np.float64))
        self.frames = np.stack([tan, nrm, np.cross(tan, nrm)], axis=3)
        self.steps = np.zeros(tan.shape + (2,))
        self.steps[:, 1:] = np.einsum("gmai,gmak->gmik", self.frames[:, :-1], self.frames[:, 1:, :, :2])


def guide_table(samples, root_frames, rest=None):
    """Origins and frames along the guides.

    samples (G, M, 3) guide points at the parameter grid, root_frames (G, 3, 3) this
    frame's root frames (columns tangent, normal, binormal), rest: the guides' `RestFrames`
    (None: these samples are the rest pose, and the table holds the rest frames) ->
    table (12, G * M) float64: rows 0-2 origin, 3-5 tangent, 6-8 normal, 9-11 binormal;
    column g * M + j is guide g at grid sample j. The tangent is the direction of the segment
    arriving at the sample (the root frame's at the root).

    Carried from rest: sample j's frame is predicted as frame j-1 times the rest step from j-1 to
    j (that is, Q_{j-1} times its rest frame), then turned by the minimal rotation from the
    predicted tangent to the segment's direction. Where the segment points (within 1e-9) straight
    back along the prediction there is no minimal rotation; the half turn about the predicted
    normal is used, so the frame is always defined.
    """
    samples = np.asarray(samples, dtype=np.float64)
    root_frames = np.asarray(root_frames, dtype=np.float64)
    G, M, _ = samples.shape
    if rest is None:
        axes = RestFrames(samples, root_frames).frames
    else:
        dirs = _segment_directions(samples, root_frames[:, :, 0])
        axes = np.empty((G, M, 3, 3))
        axes[:, 0] = root_frames
        for j in range(1, M):
            prev, step = axes[:, j - 1], rest.steps[:, j]
            predicted = prev @ step  # (G, 3, 2): the predicted tangent and normal
            p, m, d = normalize(predicted[:, :, 0]), predicted[:, :, 1], dirs[:, j]
            n = np.where(((p * d).sum(axis=1) < -1.0 + 1e-9)[:, None], m, _min_rotate(m, p, d))
            n = normalize(n - (n * d).sum(axis=1, keepdims=True) * d)
            axes[:, j, :, 0], axes[:, j, :, 1], axes[:, j, :, 2] = d, n, np.cross(d, n)
    table = np.concatenate([samples[:, :, None, :], axes.transpose(0, 1, 3, 2)], axis=2)  # (G, M, 4, 3)
    return np.ascontiguousarray(table.reshape(G * M, TABLE_ROWS).T)
