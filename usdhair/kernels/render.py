"""The preview renderer: a z-buffer rasterizer for hair ribbons and meshes, with self-shadowing.

Pure numpy + numba + scipy (never pxr). Everything is in world units, float64 in; images are
``(height, width, 3) float32`` display-referred RGB in [0, 1], row 0 at the top.

Curves are flat, as USD stores them: ``points (N, 3)`` with ``counts (H,)`` CVs per hair. Each
segment is a camera-facing ribbon (a thick line in screen space, round-capped, as wide as the
curve's width, never under MIN_WIDTH_PIXELS) rasterized at ``supersample``² samples per pixel.

Lighting: a key light and a rim light (from behind the subject), each with its **transmittance
through the hair**: every ribbon between a point and the light lets (1 - RIBBON_OPACITY) of the
light through. The transmittance is looked up in an opacity map per light (an orthographic grid
along the light's direction; each ribbon segment deposits its optical depth -ln(1 - opacity) x
its covered fraction of a map texel into the voxels it crosses; a prefix sum along the light
gives the optical depth at every point: exp(-depth) is the product of (1 - opacity) over the
ribbons the occlusion ray from the point to the light passes through, at the map's resolution).
Meshes are opaque: a depth map along each light gives their shadows (on hair and on meshes).
Hair is shaded Kajiya-Kay, meshes Lambert (smooth vertex normals, two-sided).
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import ndimage

from .curves import offsets
from .geometry import normalize

BACKGROUND = np.array([0.16, 0.17, 0.19])
HAIR_COLOR = np.array([0.55, 0.36, 0.2])
MESH_COLOR = np.array([0.78, 0.72, 0.66])
GUIDE_COLOR = np.array([0.2, 0.95, 0.85])
RIM_COLOR = np.array([1.0, 0.95, 0.85])
MIN_WIDTH_PIXELS = 0.75   # ribbons are never thinner than this on screen (no sub-pixel aliasing)
GUIDE_WIDTH_PIXELS = 1.0  # --show-guides overlay ribbons
RIBBON_OPACITY = 0.4      # the fraction of light one ribbon stops on the way to a light
OPACITY_MAP = (192, 192, 96)  # opacity map voxels: across, across, along the light
DEPTH_MAP = 768               # mesh shadow depth map texels (square)
AMBIENT, KEY, RIM = 0.16, 0.85, 0.55
_EMPTY = np.int64(-1)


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
    near: float = 0.0  # nothing nearer than this along the view is drawn (a clipping plane)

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
        world_up, front = _axes(up_axis)
        side = np.cross(world_up, front)
        back = normalize(view[0] * side + view[1] * world_up + view[2] * front)
        right = normalize(np.cross(world_up, back))
        up = np.cross(back, right)
        tan_y = np.tan(np.radians(fov_y) / 2.0)
        tan_x = tan_y * aspect
        distance = radius / np.sin(np.arctan(min(tan_x, tan_y))) * 1.05
        return cls(centre + distance * back, right, up, back, float(tan_x), float(tan_y))

    def project(self, points, width, height):
        """points (n, 3) -> (x (n,), y (n,) in pixels of a width x height image, row 0 at the top;
        depth (n,) along the view, <= 0 behind the eye)."""
        c = np.asarray(points, dtype=np.float64) - self.eye
        depth = -(c @ self.back)
        safe = np.where(depth > 1e-9, depth, 1e-9)
        x = (0.5 + 0.5 * (c @ self.right) / (safe * self.tan_x)) * width
        y = (0.5 - 0.5 * (c @ self.up) / (safe * self.tan_y)) * height
        return x, y, depth

    def pixel_size(self, points, height):
        """points (n, 3) -> (n,) world size of one pixel at each point's depth."""
        depth = np.maximum((self.eye - points) @ self.back, 1e-9)
        return depth * 2.0 * self.tan_y / height

    def view_dirs(self, points):
        """points (n, 3) -> (n, 3) unit directions from the points toward the eye."""
        return normalize(self.eye - points)


def _axes(up_axis):
    if up_axis == "Z":
        return np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])
    return np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- rasterization kernels

@njit(cache=True, nogil=True)
def raster_segments(x, y, z, half, seg, depth, ident, param, id_base, near=0.0, row0=0, row1=-1):
    """Z-buffer thick round-capped lines. x, y (P,) pixel coords, z (P,) depth (> 0 in front),
    half (P,) half-width in pixels; seg (S,) int64 first CV of each segment (CV seg[k] to
    seg[k] + 1). depth (H, W) float32, ident (H, W) int64, param (H, W) float32 are updated in
    place where a segment is nearer (and not nearer than `near`): ident = id_base + k, param =
    the segment parameter t. Only rows row0 .. row1 - 1 are drawn (row1 < 0: to the last), so
    that threads can share the image by bands."""
    h, w = depth.shape
    top = h if row1 < 0 else min(row1, h)
    for k in range(len(seg)):
        a = seg[k]
        b = a + 1
        if z[a] <= 0.0 or z[b] <= 0.0:
            continue
        x0, y0, x1, y1 = x[a], y[a], x[b], y[b]
        r = max(half[a], half[b])
        ymin = max(int(np.floor(min(y0, y1) - r)), row0)
        ymax = min(int(np.ceil(max(y0, y1) + r)), top - 1)
        bx0 = max(int(np.floor(min(x0, x1) - r)), 0)
        bx1 = min(int(np.ceil(max(x0, x1) + r)), w - 1)
        if ymin > ymax or bx0 > bx1:
            continue
        dx, dy = x1 - x0, y1 - y0
        l2 = dx * dx + dy * dy
        length = np.sqrt(l2)
        for py in range(ymin, ymax + 1):
            cy = py + 0.5
            lo, hi = bx0, bx1
            if abs(dy) > 1e-6 * (length + 1.0):  # pixel centres in the band |distance to the line| <= r
                xc = x0 + (cy - y0) * dx / dy
                span = r * length / abs(dy)
                lo = max(lo, int(np.ceil(xc - span - 0.5)))
                hi = min(hi, int(np.floor(xc + span - 0.5)))
            for px in range(lo, hi + 1):
                cx = px + 0.5
                t = 0.0
                if l2 > 0.0:
                    t = min(max(((cx - x0) * dx + (cy - y0) * dy) / l2, 0.0), 1.0)
                ex = x0 + t * dx - cx
                ey = y0 + t * dy - cy
                rr = half[a] + t * (half[b] - half[a])
                if ex * ex + ey * ey <= rr * rr:
                    zz = z[a] + t * (z[b] - z[a])
                    if near <= zz < depth[py, px]:
                        depth[py, px] = zz
                        ident[py, px] = id_base + k
                        param[py, px] = t


@njit(cache=True, nogil=True)
def raster_triangles(x, y, z, tris, depth, ident, bary, id_base, near=0.0):
    """Z-buffer triangles. x, y (V,) pixel coords, z (V,) depth (> 0 in front), tris (T, 3) int;
    depth (H, W) float32, ident (H, W) int64, bary (H, W, 2) float32 (weights of vertices 1, 2)
    updated in place where a triangle is nearer (and not nearer than `near`; ident = id_base +
    triangle)."""
    h, w = depth.shape
    for k in range(len(tris)):
        i0, i1, i2 = tris[k, 0], tris[k, 1], tris[k, 2]
        if z[i0] <= 0.0 or z[i1] <= 0.0 or z[i2] <= 0.0:
            continue
        x0, y0, x1, y1, x2, y2 = x[i0], y[i0], x[i1], y[i1], x[i2], y[i2]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        xmin = max(int(np.floor(min(x0, x1, x2))), 0)
        xmax = min(int(np.ceil(max(x0, x1, x2))), w - 1)
        ymin = max(int(np.floor(min(y0, y1, y2))), 0)
        ymax = min(int(np.ceil(max(y0, y1, y2))), h - 1)
        inv = 1.0 / area
        for py in range(ymin, ymax + 1):
            cy = py + 0.5
            for px in range(xmin, xmax + 1):
                cx = px + 0.5
                b1 = ((cx - x0) * (y2 - y0) - (x2 - x0) * (cy - y0)) * inv
                b2 = ((x1 - x0) * (cy - y0) - (cx - x0) * (y1 - y0)) * inv
                b0 = 1.0 - b1 - b2
                if b0 < 0.0 or b1 < 0.0 or b2 < 0.0:
                    continue
                zz = b0 * z[i0] + b1 * z[i1] + b2 * z[i2]
                if near <= zz < depth[py, px]:
                    depth[py, px] = zz
                    ident[py, px] = id_base + k
                    bary[py, px, 0] = b1
                    bary[py, px, 1] = b2


@njit(cache=True, nogil=True)
def splat_segments(gx, gy, gz, amount, seg, grid):
    """Deposit amount[k] along segment k (CV seg[k] to seg[k] + 1) into grid (X, Y, Z) float32,
    spread evenly over samples half a voxel apart; g* (P,) are voxel coordinates."""
    nx, ny, nz = grid.shape
    for k in range(len(seg)):
        a = seg[k]
        b = a + 1
        dx, dy, dz = gx[b] - gx[a], gy[b] - gy[a], gz[b] - gz[a]
        n = int(2.0 * np.sqrt(dx * dx + dy * dy + dz * dz)) + 1
        share = amount[k] / n
        for i in range(n):
            t = (i + 0.5) / n
            ix = int(np.floor(gx[a] + t * dx))
            iy = int(np.floor(gy[a] + t * dy))
            iz = int(np.floor(gz[a] + t * dz))
            if 0 <= ix < nx and 0 <= iy < ny and 0 <= iz < nz:
                grid[ix, iy, iz] += share


def _banded(kernel, args, rows, threads=2):
    """Run a raster kernel (its last two arguments row0, row1) on `threads` bands of rows at once."""
    cuts = np.linspace(0, rows, threads + 1).astype(int)
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(lambda i: kernel(*args, int(cuts[i]), int(cuts[i + 1])), range(threads)))


# --------------------------------------------------------------------------- shadows

class LightMaps:
    """Transmittance toward one directional light: hair through an opacity map, meshes by a depth map.

    light (3,) unit direction toward the light; hair (points (N, 3), seg (S,), seg_width (S,)
    world widths, seg_length (S,)); meshes (vertices (V, 3), triangles (T, 3)) concatenated;
    lo, hi (3,) the scene's bounds.
    """

    def __init__(self, light, hair, meshes, lo, hi, opacity=RIBBON_OPACITY):
        up = np.array([0.0, 1.0, 0.0]) if abs(light[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        self.ax = normalize(np.cross(up, light))
        self.ay = np.cross(light, self.ax)
        self.az = -np.asarray(light, dtype=np.float64)  # depth grows away from the light
        corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])])
        proj = corners @ np.stack([self.ax, self.ay, self.az], axis=1)
        pad = 0.02 * float((proj.max(axis=0) - proj.min(axis=0)).max()) + 1e-6
        self.lo, self.hi = proj.min(axis=0) - pad, proj.max(axis=0) + pad
        span = self.hi - self.lo
        self.voxel = span / np.array(OPACITY_MAP)
        points, seg, seg_width, seg_length = hair
        self.optical = None
        if len(seg):
            g = self._grid(points, OPACITY_MAP)
            texel = self.voxel[0] * self.voxel[1]
            sigma = -np.log1p(-opacity)
            # optical depth per segment: its covered fraction of a texel, times -ln(1 - opacity)
            amount = (sigma * seg_width * seg_length / texel).astype(np.float64)
            cuts = (0, len(seg) // 2, len(seg))  # two threads, a grid each (the kernel releases the GIL)
            grids = [np.zeros(OPACITY_MAP, dtype=np.float32) for _ in range(2)]
            gx, gy, gz = (np.ascontiguousarray(g[:, i]) for i in range(3))
            with ThreadPoolExecutor(2) as pool:
                list(pool.map(lambda i: splat_segments(gx, gy, gz, amount[cuts[i]:cuts[i + 1]], seg[cuts[i]:cuts[i + 1]],
                                                       grids[i]), range(2)))
            grid = grids[0] + grids[1]
            grid = ndimage.uniform_filter(grid, size=(3, 3, 1), mode="constant")
            optical = np.zeros((OPACITY_MAP[0], OPACITY_MAP[1], OPACITY_MAP[2] + 1), dtype=np.float32)
            np.cumsum(grid, axis=2, out=optical[:, :, 1:])
            self.optical = optical
        self.depth = None
        vertices, triangles = meshes
        if len(triangles):
            size = (DEPTH_MAP, DEPTH_MAP)
            g = self._grid(vertices, size + (1,))
            depth = np.full(size, np.inf, dtype=np.float32)
            raster_triangles(g[:, 0], g[:, 1], (vertices @ self.az - self.lo[2]) / span[2] + 1.0,
                             np.ascontiguousarray(triangles, dtype=np.int64), depth,
                             np.zeros(size, dtype=np.int64), np.zeros(size + (2,), dtype=np.float32), 0)
            self.depth = depth
            self.depth_span = span[2]
            self.depth_texel = span[:2] / np.array(size)

    def _grid(self, points, shape):
        """points (n, 3) -> (n, 3) voxel coordinates in a grid of `shape` over the light box."""
        scale = np.array(shape, dtype=np.float64) / (self.hi - self.lo)
        p = np.asarray(points, dtype=np.float64)
        out = np.empty((len(p), 3))
        for i, axis in enumerate((self.ax, self.ay, self.az)):  # (n, 3) @ (3,): no BLAS threads
            out[:, i] = (p[:, 0] * axis[0] + p[:, 1] * axis[1] + p[:, 2] * axis[2] - self.lo[i]) * scale[i]
        return out

    def transmittance(self, points, bias=1.5):
        """points (n, 3) -> (n,) float64 in [0, 1]: the light reaching them (hair and mesh shadows).
        bias: voxels along the light a point's own deposit is skipped by."""
        out = np.ones(len(points))
        if not len(points):
            return out
        if self.optical is not None:
            g = self._grid(points, OPACITY_MAP)
            optical_lookup(self.optical, g[:, 0] - 0.5, g[:, 1] - 0.5, g[:, 2] - bias, out)
        if self.depth is not None:
            size = self.depth.shape
            g = self._grid(points, size + (1,))
            z = (np.asarray(points) @ self.az - self.lo[2]) / self.depth_span + 1.0
            eps = 2.5 * float(self.depth_texel.max()) / self.depth_span
            depth_lookup(self.depth, g[:, 0], g[:, 1], z, eps, out)
        return out


@njit(cache=True, nogil=True)
def optical_lookup(optical, gx, gy, gz, out):
    """out (n,) *= exp(-optical depth) at voxel coordinates g* (n,), trilinear; optical (X, Y, Z)."""
    nx, ny, nz = optical.shape
    for i in range(len(gx)):
        x = min(max(gx[i], 0.0), nx - 1.000001)
        y = min(max(gy[i], 0.0), ny - 1.000001)
        z = min(max(gz[i], 0.0), nz - 1.000001)
        ix, iy, iz = int(x), int(y), int(z)
        fx, fy, fz = x - ix, y - iy, z - iz
        d = 0.0
        for ox in range(2):
            wx = fx if ox else 1.0 - fx
            for oy in range(2):
                wy = fy if oy else 1.0 - fy
                d += wx * wy * ((1.0 - fz) * optical[ix + ox, iy + oy, iz] + fz * optical[ix + ox, iy + oy, iz + 1])
        out[i] *= np.exp(-max(d, 0.0))


@njit(cache=True, nogil=True)
def depth_lookup(depth, gx, gy, z, eps, out):
    """out (n,) *= the lit fraction of a 3x3 percentage-closer lookup: z <= depth + eps, with
    depth (rows, columns) indexed at (gy, gx) texel coordinates."""
    nj, ni = depth.shape
    for k in range(len(gx)):
        i0, j0 = int(np.floor(gx[k])), int(np.floor(gy[k]))
        lit = 0.0
        for oj in range(-1, 2):
            j = min(max(j0 + oj, 0), nj - 1)
            for oi in range(-1, 2):
                i = min(max(i0 + oi, 0), ni - 1)
                if z[k] <= depth[j, i] + eps:
                    lit += 1.0
        out[k] *= lit / 9.0


# --------------------------------------------------------------------------- colours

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


def collision_colors(weight):
    """weight (n,) collision blend in [0, 1] -> (n, 3): grey (untouched) to red (moved fully onto
    the dominant guide's carry)."""
    w = np.clip(np.asarray(weight, dtype=np.float64), 0.0, 1.0)[:, None]
    return (1.0 - w) * np.array([0.42, 0.42, 0.45]) + w * np.array([1.0, 0.12, 0.08])


# --------------------------------------------------------------------------- the renderer

def _merge_hair(hair):
    """hair list -> (points (N, 3), counts (H,), widths (N,) or None per CV, colors (N, 3))."""
    items = [h for h in hair if len(h[0])]
    if not items:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3))
    points = np.concatenate([np.asarray(h[0], dtype=np.float64).reshape(-1, 3) for h in items])
    counts = np.concatenate([np.asarray(h[1], dtype=np.int64) for h in items])
    widths = np.concatenate([np.full(len(h[0]), np.nan) if h[2] is None else np.asarray(h[2], dtype=np.float64)
                             for h in items])
    colors = np.concatenate([np.broadcast_to(HAIR_COLOR, (len(h[0]), 3)) if h[3] is None else np.asarray(h[3])
                             for h in items])
    return points, counts, widths, colors


def _merge_meshes(meshes):
    """mesh list -> (vertices (V, 3), triangles (T, 3), per-triangle colors (T, 3))."""
    verts, tris, cols, base = [], [], [], 0
    for mesh in meshes:
        v, t = mesh[0], mesh[1]
        color = mesh[2] if len(mesh) > 2 and mesh[2] is not None else MESH_COLOR
        if len(t) == 0:
            continue
        v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
        verts.append(v)
        tris.append(np.asarray(t, dtype=np.int64).reshape(-1, 3) + base)
        cols.append(np.broadcast_to(np.asarray(color, dtype=np.float64), (len(tris[-1]), 3)))
        base += len(v)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3))
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(cols)


def segments(counts):
    """counts (H,) -> (S,) int64 the first CV of every segment (CV k to k + 1)."""
    counts = np.asarray(counts, dtype=np.int64)
    starts = offsets(counts)
    last = np.zeros(int(starts[-1]), dtype=bool)
    last[starts[1:][counts > 0] - 1] = True
    return np.flatnonzero(~last)


def vertex_normals(vertices, triangles):
    """(V, 3), (T, 3) -> (V, 3) area-weighted unit vertex normals."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    face = np.cross(b - a, c - a)
    n = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(n, triangles[:, i], face)
    return normalize(n)


def default_lights(camera):
    """(key, rim) unit directions toward the lights: key above, right, in front of the subject;
    rim behind the subject, above and to the left."""
    key = normalize(0.45 * camera.right + 0.6 * camera.up + 0.7 * camera.back)
    rim = normalize(-0.7 * camera.right + 0.6 * camera.up - 0.9 * camera.back)
    return key, rim


def _kajiya(tangent, light, view, shininess=40.0):
    tl, tv = tangent @ light, (tangent * view).sum(axis=1)
    sin_l = np.sqrt(np.clip(1.0 - tl * tl, 0.0, 1.0))
    sin_v = np.sqrt(np.clip(1.0 - tv * tv, 0.0, 1.0))
    spec = np.clip(sin_l * sin_v - tl * tv, 0.0, 1.0) ** shininess
    return sin_l, spec


def render(camera, width, height, hair=(), meshes=(), supersample=2, light=None, rim=True, shadows=True,
           guides=None):
    """Rasterize hair ribbons and meshes into an image.

    hair: list of (points (N, 3), counts (H,), widths (N,) or None, colors (N, 3) or None).
    meshes: list of (vertices (V, 3), triangles (T, 3)[, color (3,) or None: MESH_COLOR]).
    light: unit direction toward the key light (default: above, right, in front of the camera);
    rim: add the rim light; shadows: transmittance toward the lights (see the module docstring).
    guides: optional (points (N, 3), counts (H,)): drawn over the image as GUIDE_COLOR ribbons.
    -> (height, width, 3) float32.
    """
    s = int(supersample)
    W, H = width * s, height * s
    key, rim_dir = default_lights(camera)
    if camera.near > 0:  # a cross-section: light it from the camera, through the cut
        key = normalize(0.2 * camera.right + 0.25 * camera.up + camera.back)
    if light is not None:
        key = normalize(np.asarray(light, dtype=np.float64))
    points, counts, widths, colors = _merge_hair(hair)
    vertices, triangles, tri_colors = _merge_meshes(meshes)
    seg = segments(counts)
    depth = np.full((H, W), np.inf, dtype=np.float32)
    ident = np.full((H, W), _EMPTY, dtype=np.int64)
    param = np.zeros((H, W), dtype=np.float32)
    bary = np.zeros((H, W, 2), dtype=np.float32)
    if len(seg):
        x, y, z = camera.project(points, W, H)
        pixel = camera.pixel_size(points, height)
        w = np.where(np.isnan(widths), pixel, np.maximum(widths, 0.0))
        half = 0.5 * s * np.maximum(w / pixel, MIN_WIDTH_PIXELS)
        _banded(raster_segments, (x, y, z, half, seg, depth, ident, param, 0, camera.near), H)
    if len(triangles):
        x, y, z = camera.project(vertices, W, H)
        raster_triangles(x, y, z, triangles, depth, ident, bary, len(seg), camera.near)
    image = np.broadcast_to(BACKGROUND, (H * W, 3)).astype(np.float64)
    hit = ident.reshape(-1)
    rows_h = np.flatnonzero((hit >= 0) & (hit < len(seg)))
    rows_m = np.flatnonzero(hit >= len(seg))
    maps = []
    if shadows and (len(rows_h) or len(rows_m)):
        allp = np.concatenate([points, vertices])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        seg_vec = points[seg + 1] - points[seg] if len(seg) else np.zeros((0, 3))
        seg_len = np.linalg.norm(seg_vec, axis=1)
        wseg = 0.5 * (widths[seg] + widths[seg + 1]) if len(seg) else np.zeros(0)
        # Unauthored widths: a nominal 1/2000 of the scene per ribbon.
        wseg = np.where(np.isnan(wseg), float(np.linalg.norm(hi - lo)) / 2000.0, wseg)
        s_seg, s_tri = np.arange(len(seg)), triangles
        if camera.near > 0:  # a cross-section: what the near plane cuts away casts no shadow either
            beyond = camera.project(points, W, H)[2] >= camera.near if len(points) else np.zeros(0, bool)
            s_seg = np.flatnonzero(beyond[seg] | beyond[seg + 1]) if len(seg) else s_seg
            vb = camera.project(vertices, W, H)[2] >= camera.near if len(vertices) else np.zeros(0, bool)
            s_tri = triangles[vb[triangles].any(axis=1)] if len(triangles) else triangles
        for d in (key, rim_dir) if rim else (key,):
            maps.append(LightMaps(d, (points, seg[s_seg], wseg[s_seg], seg_len[s_seg]), (vertices, s_tri), lo, hi))
    if len(rows_h):
        k = hit[rows_h]
        t = param.reshape(-1)[rows_h].astype(np.float64)[:, None]
        a = seg[k]
        p = points[a] + t * (points[a + 1] - points[a])
        tangent = normalize(points[a + 1] - points[a])
        base = colors[a] + t * (colors[a + 1] - colors[a])
        view = camera.view_dirs(p)
        diff, spec = _kajiya(tangent, key, view)
        tk = maps[0].transmittance(p) if maps else np.ones(len(p))
        c = base * (AMBIENT + KEY * diff * tk)[:, None] + (0.3 * spec * tk)[:, None]
        if rim:
            rdiff, rspec = _kajiya(tangent, rim_dir, view, shininess=12.0)
            tr = maps[1].transmittance(p) if len(maps) > 1 else np.ones(len(p))
            c += (RIM * tr * (0.5 * rdiff + rspec))[:, None] * (0.4 * base + 0.6 * RIM_COLOR)
        image[rows_h] = c
    if len(rows_m):
        k = hit[rows_m] - len(seg)
        b = bary.reshape(-1, 2)[rows_m].astype(np.float64)
        tri = triangles[k]
        b0 = 1.0 - b[:, 0] - b[:, 1]
        p = (b0[:, None] * vertices[tri[:, 0]] + b[:, :1] * vertices[tri[:, 1]] + b[:, 1:] * vertices[tri[:, 2]])
        vn = vertex_normals(vertices, triangles)
        n = normalize(b0[:, None] * vn[tri[:, 0]] + b[:, :1] * vn[tri[:, 1]] + b[:, 1:] * vn[tri[:, 2]])
        view = camera.view_dirs(p)
        n = np.where(((n * view).sum(axis=1) < 0)[:, None], -n, n)  # two-sided: face the eye
        tk = maps[0].transmittance(p + 1e-4 * n) if maps else np.ones(len(p))
        c = tri_colors[k] * (AMBIENT + KEY * np.clip(n @ key, 0.0, 1.0) * tk)[:, None]
        if rim:
            tr = maps[1].transmittance(p + 1e-4 * n) if len(maps) > 1 else np.ones(len(p))
            fres = (1.0 - np.clip((n * view).sum(axis=1), 0.0, 1.0)) ** 3
            c += (RIM * fres * np.clip(n @ rim_dir + 0.3, 0.0, 1.0) * tr)[:, None] * RIM_COLOR
        image[rows_m] = c
    image = image.reshape(H, W, 3)
    if guides is not None and len(guides[0]):
        gp = np.asarray(guides[0], dtype=np.float64).reshape(-1, 3)
        gseg = segments(guides[1])
        gdepth = np.full((H, W), np.inf, dtype=np.float32)
        gident = np.full((H, W), _EMPTY, dtype=np.int64)
        x, y, z = camera.project(gp, W, H)
        raster_segments(x, y, z, np.full(len(gp), 0.5 * s * GUIDE_WIDTH_PIXELS), gseg, gdepth, gident,
                        np.zeros((H, W), dtype=np.float32), 0, camera.near)
        cover = gident >= 0
        # Guides drawn over everything; darker where the hair is in front of them.
        behind = cover & (depth < gdepth)
        image[cover] = 0.3 * image[cover] + 0.7 * GUIDE_COLOR
        image[behind] = 0.5 * image[behind] + 0.5 * GUIDE_COLOR * 0.6
    image = image.reshape(height, s, width, s, 3).mean(axis=(1, 3))
    return np.clip(image, 0.0, 1.0).astype(np.float32)
