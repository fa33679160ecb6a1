"""A small embree ray caster for previews: camera rays, camera-facing hair ribbons, shading.

Pure numpy + embreex (never pxr). Everything is in world units, float64 in and out; like
``collision.Collider``, the scene and the rays are mapped into a unit box around the geometry
before embree's float32, so precision does not depend on where the groom sits.

Curves are flat, as USD stores them: ``points (N, 3)`` with ``counts (H,)`` CVs per hair.
Images are ``(height, width, 3) float32`` linear RGB in [0, 1], row 0 at the top.
"""

from dataclasses import dataclass

import numpy as np
from embreex import mesh_construction, rtcore_scene

from .curves import offsets
from .geometry import normalize

BACKGROUND = np.array([0.16, 0.17, 0.19])
HAIR_COLOR = np.array([0.55, 0.36, 0.2])
MESH_COLOR = np.array([0.78, 0.72, 0.66])
MIN_WIDTH_PIXELS = 0.75  # ribbons are never thinner than this on screen (no sub-pixel aliasing)
_FAR = 1e30


@dataclass
class Camera:
    """A pinhole camera: eye (3,), orthonormal right/up/back (3,) (it looks along -back, like a
    USD camera along its -Z), tan_x/tan_y the tangents of the half field of view."""

    eye: np.ndarray
    right: np.ndarray
    up: np.ndarray
    back: np.ndarray
    tan_x: float
    tan_y: float

    @classmethod
    def from_matrix(cls, matrix, tan_x, tan_y):
        """matrix (4, 4) camera-to-world, row-vector convention (USD's): rows 0-2 are the camera's
        X, Y, Z axes in world space, row 3 its position."""
        m = np.asarray(matrix, dtype=np.float64)
        right, up, back = (normalize(m[i, :3]) for i in range(3))
        return cls(m[3, :3].copy(), right, up, back, float(tan_x), float(tan_y))

    @classmethod
    def framing(cls, lo, hi, aspect, up_axis="Y", fov_y=30.0, view=(0.35, 0.2, 1.0)):
        """A perspective camera that frames the box lo-hi (3,) from the front (+Z toward -Z for a
        Y-up stage, -Y toward +Y for Z-up), a little from the side and above, `view` in
        (side, up, front) units. aspect = width / height; fov_y in degrees."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        centre = 0.5 * (lo + hi)
        radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
        if up_axis == "Z":
            world_up, front = np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])
        else:
            world_up, front = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
        side = np.cross(world_up, front)
        back = normalize(view[0] * side + view[1] * world_up + view[2] * front)
        right = normalize(np.cross(world_up, back))
        up = np.cross(back, right)
        tan_y = np.tan(np.radians(fov_y) / 2.0)
        tan_x = tan_y * aspect
        distance = radius / np.sin(np.arctan(min(tan_x, tan_y))) * 1.05
        return cls(centre + distance * back, right, up, back, float(tan_x), float(tan_y))

    def rays(self, width, height, supersample=1):
        """-> origins (3,), dirs (height*s, width*s, 3) unit: s x s rays per pixel on a grid."""
        s = int(supersample)
        x = ((np.arange(width * s) + 0.5) / (width * s)) * 2.0 - 1.0
        y = 1.0 - ((np.arange(height * s) + 0.5) / (height * s)) * 2.0
        d = (x[None, :, None] * self.tan_x * self.right + y[:, None, None] * self.tan_y * self.up
             - self.back[None, None, :])
        return self.eye, normalize(d.reshape(-1, 3)).reshape(height * s, width * s, 3)

    def pixel_size(self, points, height):
        """points (n, 3) -> (n,) world size of one pixel at each point's depth."""
        depth = np.maximum((self.eye - points) @ self.back, 1e-9)
        return depth * 2.0 * self.tan_y / height


def ribbons(points, counts, widths, camera, height):
    """Camera-facing ribbons for curves: two vertices per CV, two triangles per segment.

    points (N, 3), counts (H,), widths (N,) world widths (None: one pixel) ->
    (vertices (2N, 3), triangles (2S, 3) int32, segment_cv (S,) the first CV of each segment,
    tangents (S, 3) unit). Triangle 2k and 2k+1 belong to segment k.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(counts, dtype=np.int64)
    n = len(points)
    starts = offsets(counts)[:-1]
    last = np.zeros(n, dtype=bool)
    last[starts + counts - 1] = True
    first = np.zeros(n, dtype=bool)
    first[starts] = True
    nxt = np.where(last, np.arange(n), np.arange(n) + 1)
    prv = np.where(first, np.arange(n), np.arange(n) - 1)
    tangent = normalize(points[np.minimum(nxt, n - 1)] - points[np.maximum(prv, 0)])
    pixel = camera.pixel_size(points, height)
    w = pixel if widths is None else np.maximum(np.asarray(widths, dtype=np.float64), 0.0)
    w = np.maximum(w, MIN_WIDTH_PIXELS * pixel)
    side = normalize(np.cross(tangent, camera.eye - points)) * (0.5 * w)[:, None]
    vertices = np.empty((2 * n, 3))
    vertices[0::2] = points - side
    vertices[1::2] = points + side
    seg = np.flatnonzero(~last)  # segment k runs from CV seg[k] to seg[k] + 1
    a0, a1, b0, b1 = 2 * seg, 2 * seg + 1, 2 * seg + 2, 2 * seg + 3
    triangles = np.empty((2 * len(seg), 3), dtype=np.int32)
    triangles[0::2] = np.stack([a0, a1, b1], axis=1)
    triangles[1::2] = np.stack([a0, b1, b0], axis=1)
    tangents = normalize(points[seg + 1] - points[seg])
    return vertices, triangles, seg, tangents


def hue_colors(ids):
    """ids (n,) int -> (n, 3) a saturated hue per distinct id (golden-angle spaced)."""
    _, index = np.unique(np.asarray(ids), return_inverse=True)
    h = (index * 0.618034 + 0.05) % 1.0
    k = (np.array([5.0, 3.0, 1.0])[None, :] + h[:, None] * 6.0) % 6.0
    s, v = 0.65, 0.95
    return v - v * s * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)


def blend_colors(blend):
    """blend (n,) in [0, 1] -> (n, 3): dark blue (interpolated) to bright yellow (fully clumped)."""
    b = np.clip(np.asarray(blend, dtype=np.float64), 0.0, 1.0)[:, None]
    return (1.0 - b) * np.array([0.08, 0.1, 0.3]) + b * np.array([1.0, 0.9, 0.35])


def render(camera, width, height, hair=(), meshes=(), supersample=2, light=None):
    """Ray cast hair ribbons and meshes into an image.

    hair: list of (points (N, 3), counts (H,), widths (N,) or None, colors (N, 3) or None).
    meshes: list of (vertices (V, 3), triangles (T, 3)).
    light: unit direction toward the key light (default: above, right, in front of the camera).
    -> (height, width, 3) float32 linear RGB.
    Hair is shaded Kajiya-Kay (diffuse sin(T, L), specular along the tangent), meshes Lambert
    (two-sided), both plus an ambient term; the background is flat.
    """
    if light is None:
        light = normalize(0.5 * camera.right + 0.8 * camera.up + 0.6 * camera.back)
    light = np.asarray(light, dtype=np.float64)
    parts, vertices_all = [], []
    for points, counts, widths, colors in hair:
        if len(points) == 0:
            continue
        v, t, seg, tang = ribbons(points, counts, widths, camera, height)
        col = np.broadcast_to(HAIR_COLOR, (len(points), 3)) if colors is None else np.asarray(colors)
        seg_color = 0.5 * (col[seg] + col[seg + 1])
        parts.append(("hair", v, t, (np.repeat(tang, 2, axis=0), np.repeat(seg_color, 2, axis=0))))
        vertices_all.append(v)
    for vertices, triangles in meshes:
        if len(triangles) == 0:
            continue
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        parts.append(("mesh", v, np.asarray(triangles, dtype=np.int32).reshape(-1, 3), None))
        vertices_all.append(v)
    s = int(supersample)
    image = np.broadcast_to(BACKGROUND, (height * s, width * s, 3)).astype(np.float64)
    if parts:
        allv = np.concatenate(vertices_all)
        lo, hi = allv.min(axis=0), allv.max(axis=0)
        centre, scale = 0.5 * (lo + hi), max(float((hi - lo).max()), 1e-12)
        scene = rtcore_scene.EmbreeScene()
        keep = []
        for _, v, t, _ in parts:
            local = np.ascontiguousarray((v - centre) / scale, dtype=np.float32)
            keep.append((local, np.ascontiguousarray(t, dtype=np.int32)))
            keep.append(mesh_construction.TriangleMesh(scene, *keep[-1]))
        eye, dirs = camera.rays(width, height, s)
        flat = dirs.reshape(-1, 3)
        origins = np.ascontiguousarray(np.broadcast_to((eye - centre) / scale, flat.shape), dtype=np.float32)
        out = scene.run(origins, np.ascontiguousarray(flat, dtype=np.float32),
                        dists=np.full(len(flat), _FAR, dtype=np.float32), output=1)
        geom, prim = out["geomID"], out["primID"]
        color = image.reshape(-1, 3).copy()
        view = -flat
        for g, (kind, _, _, extra) in enumerate(parts):
            rows = np.flatnonzero(geom == g)
            if not len(rows):
                continue
            v = view[rows]
            if kind == "hair":
                tang, base = extra[0][prim[rows]], extra[1][prim[rows]]
                tl, tv = tang @ light, (tang * v).sum(axis=1)
                sin_l = np.sqrt(np.clip(1.0 - tl * tl, 0.0, 1.0))
                sin_v = np.sqrt(np.clip(1.0 - tv * tv, 0.0, 1.0))
                spec = np.clip(sin_l * sin_v - tl * tv, 0.0, 1.0) ** 40
                color[rows] = base * (0.25 + 0.8 * sin_l)[:, None] + 0.35 * spec[:, None]
            else:
                n = normalize(out["Ng"][rows].astype(np.float64))
                n = np.where(((n * v).sum(axis=1) < 0)[:, None], -n, n)  # two-sided: face the eye
                lam = np.clip(n @ light, 0.0, 1.0)
                color[rows] = MESH_COLOR * (0.25 + 0.75 * lam)[:, None]
        image = color.reshape(height * s, width * s, 3)
    image = image.reshape(height, s, width, s, 3).mean(axis=(1, 3))
    return np.clip(image, 0.0, 1.0).astype(np.float32)
