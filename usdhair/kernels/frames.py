"""Guide frames: a rotation-minimizing frame at every sample along every guide.

The frame at a guide's root is fixed to the scalp: it is the guide's rest root frame
(first-segment tangent, a normal, a binormal) carried by the rotation of the scalp
around the root, which two connectivity neighbours' roots give. So it sees rotation
about the guide's own axis, and a guide bending at its root does not swing the render
roots around it. Up the guide, each sample's frame is the previous one turned by the
minimal rotation between consecutive segment directions (the segment arriving at the
sample; before the root, the root frame's tangent). Everything is built from
differences and dot products, so a rigid motion of the groom moves every frame by it.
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
    """Apply, per row, the minimal rotation taking unit a to unit b to v: (n, 3) each."""
    c = (a * b).sum(axis=1, keepdims=True)
    s = a + b
    return v - s * ((s * v).sum(axis=1, keepdims=True) / np.maximum(1.0 + c, 1e-12)) + 2.0 * b * (a * v).sum(
        axis=1, keepdims=True)


def guide_table(samples, root_frames):
    """Origins and transported frames along the guides.

    samples (G, M, 3) guide points at the parameter grid, root_frames (G, 3, 3) this
    frame's root frames (columns tangent, normal, binormal) -> table (12, G * M) float64:
    rows 0-2 origin, 3-5 tangent, 6-8 normal, 9-11 binormal; column g * M + j is guide g
    at grid sample j.
    """
    samples = np.asarray(samples, dtype=np.float64)
    G, M, _ = samples.shape
    tan = np.empty_like(samples)
    nrm = np.empty_like(samples)
    tan[:, 0], nrm[:, 0] = root_frames[:, :, 0], root_frames[:, :, 1]
    seg = samples[:, 1:] - samples[:, :-1]
    length = np.linalg.norm(seg, axis=2, keepdims=True)
    for j in range(1, M):
        t = np.where(length[:, j - 1] > 0, seg[:, j - 1] / np.maximum(length[:, j - 1], 1e-300), tan[:, j - 1])
        n = _min_rotate(nrm[:, j - 1], tan[:, j - 1], t)
        tan[:, j] = t
        nrm[:, j] = normalize(n - (n * t).sum(axis=1, keepdims=True) * t)
    table = np.concatenate([samples, tan, nrm, np.cross(tan, nrm)], axis=2)  # (G, M, 12)
    return np.ascontiguousarray(table.reshape(G * M, TABLE_ROWS).T)
