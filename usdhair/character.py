"""The character sample: a head with a face, ears, neck and shoulders, long parted hair, and a head
whip whose follow-through spreads the guides apart, for Figure 1 of the talk (docs/gallery.md).

`build(folder)` writes, in centimetres, Y up, 24 fps, frames 1-48 (FRAMES):
- shot.usda (root layer, metadata, cameras) sublayering shot_geo.usdc:
- /Shot/Char/Body/Head (an Xform turning about the neck, HEAD_PIVOT): the head mesh (skull,
  brow, eye sockets, nose, lips, jaw and chin, from a shaped sphere), the ears, the Scalp (the
  head's faces inside the hairline, with st) and the groom /Shot/Char/Body/Head/Hair (HAIRS render
  hairs x HAIR_CVS, in head space, combed away from a side parting, the front hairline back off
  the face until behind the ears, and falling onto the shoulders);
- /Shot/Char/Body/Neck and /Shot/Char/Body/Shoulders (the hair's collider; it shrugs,
  `shoulder_lift`, once the whip has settled: the drape changes, the guides stay clear of it and
  hairs interpolated between guides either side of the shoulder line cut in);
- /Shot/Sim/Guides (GUIDES x GUIDE_CVS, world space): the rest groom (`walk`) turned with the
  head (`head_angle`, a C-infinity whip: out, hold, back) plus a damped-spring follow-through
  (`follow_through`: the lengths lag, overshoot and settle; the guides of one strip of the scalp
  share a spring, neighbouring strips differ, `spring_groups`, so where two strips meet the guides
  part by more than the break distances during the whip and close again; the hair hanging behind
  the shoulders swings sideways), pushed clear of the head, neck and shoulders on every frame by
  smooth pushes (`animate`);
- controls: CLUMPS art-directed clumps (clump ids, a clump curve each, clumpValue, falloff),
  break distances BREAK_DISTANCE, hair:colliders -> /Shot/Char/Body/Shoulders;
- cameras /Shot/Cams/Front (three-quarter front), /Shot/Cams/Back, /Shot/Cams/BackMid (the hair's
  lengths from behind, the tips below the frame), /Shot/Cams/BackLow (the hair's
  hanging ends from behind), /Shot/Cams/Shoulder (close on the shoulder where
  interpolated hairs cut in), /Shot/Cams/Section (a cross-section: its near clipping plane cuts
  the shoulder at x = SECTION_X);
- shot_hair.usda: the shot with hair.usdc (the resolve output) layered on top.

Every guide position is a smooth (C-infinity) function of the frame: no steps, no clamps, no
sign() of anything that moves (the temporal-stability contract of DESIGN.md).
"""

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from . import tokens
from .kernels import clumps, connectivity
from .kernels.geometry import normalize
from .sample import _curves, _mesh, _write_layers, capsule

FRAMES = (1, 48)
HAIRS, HAIR_CVS = 50_000, 24
GUIDES, GUIDE_CVS = 600, 24
CLUMPS = 70
CLUMP_VALUE, CLUMP_FALLOFF = 0.85, 0.8
CLUMP_APART = 6.0                # cm: the pull fades out on guide CVs farther than this from their clump curve
BREAK_DISTANCE = (2.0, 2.6)      # cm: above most guides' spread at rest, below it across strips in the whip
HAIR_LENGTH = 34.0               # cm
HAIR_WIDTH = (0.010, 0.005)      # cm, at the root and at the tip
HEAD_RADII = np.array([7.6, 10.2, 9.4])   # skull ellipsoid half-axes (x, y, z), centred at the origin
HEAD_PIVOT = np.array([0.0, -9.0, -1.5])  # the neck: the head turns about the vertical through here
NECK = (4.6, -1.5, -6.0)         # radius, z of its axis, the height below which it pushes hair
SHOULDERS = (6.8, -22.5, -4.0, 0.75, 10.0)  # radius, centre y, centre z, z scale (flattened), half length
SHRUG = 3.5                      # cm the shoulders rise in the shrug (frames ~34-45)
WHIP = 45.0                      # degrees the head turns
PART_X = 2.2                     # the side parting, cm right of the middle, front to crown
OMEGA = np.linspace(0.25, 0.9, 8)  # radians per frame: the guides' follow-through springs (8 kinds)
REACH = 2.6                      # how much of the spring's lag the tips take
STRIPS = 36                      # strips of the scalp whose guides share a spring (spring_groups)
SWING = 0.3                      # how far the hair hanging behind the shoulders swings with the turn
SECTION_X = 8.0                  # where the Section camera's near plane cuts the shoulder
HEAD_CLEARANCE = (0.35, 0.15)    # guides, render hairs (+ jitter) lie this far out of the head
BODY_CLEARANCE = (0.8, 1.0)      # ... and of the neck and shoulders (hairs outside their guides)
SWEEP = (0.4, 1.3, 0.6, 0.25)    # the front hair's comb: aside, back, less down, less lift (off the face)
FACE_CLEAR = -2.5                # cm: hair in front of this (z) lies back on the head, behind the ears
_SOFT = 4.0                      # 1/cm: sharpness of the smooth pushes (softplus)


def _smooth_step(x):
    """0.5 (1 + tanh x): a C-infinity step."""
    return 0.5 * (1.0 + np.tanh(x))


def head_angle(frame):
    """The head's turn (degrees about the vertical through HEAD_PIVOT) at a (fractional) frame: a
    fast whip to WHIP degrees around frame 10, a hold, and back around frame 24; C-infinity."""
    f = np.asarray(frame, dtype=np.float64)
    return WHIP * (_smooth_step((f - 10.0) / 2.2) - _smooth_step((f - 24.0) / 2.6))


def shoulder_lift(frame):
    """How far (cm) the shoulders have risen at a (fractional) frame: a shrug after the whip has
    settled (up around frame 34, down around frame 45); C-infinity."""
    f = np.asarray(frame, dtype=np.float64)
    return SHRUG * (_smooth_step((f - 34.0) / 2.0) - _smooth_step((f - 45.0) / 2.0))


def follow_through(frames, omega, zeta=0.4):
    """The angle (degrees) a guide's tip is at when it follows head_angle through a damped spring.

    frames (F,) integer frames, omega (G,) natural frequencies (radians per frame) -> (G, F).
    head_angle convolved with the spring's impulse response (unit area): smooth as head_angle is.
    """
    dt = 0.125
    tau = np.arange(0.0, 60.0, dt)
    grid = np.arange(FRAMES[0] - 60.0, FRAMES[1] + dt, dt)
    theta = head_angle(grid)
    out = np.empty((len(omega), len(frames)))
    idx = np.round((np.asarray(frames, dtype=np.float64) - grid[0]) / dt).astype(np.int64)
    for g, w in enumerate(omega):  # one convolution per distinct frequency (a handful of them)
        wd = w * np.sqrt(1.0 - zeta * zeta)
        k = np.exp(-zeta * w * tau) * np.sin(wd * tau)
        k /= k.sum()
        resp = np.convolve(theta, k)[:len(grid)]
        out[g] = resp[idx]
    return out


def _rot_y(angle_deg):
    """(..., 3, 3) rotations about +y (column vectors) for angles in degrees."""
    a = np.radians(angle_deg)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _softplus(x):
    return np.logaddexp(0.0, _SOFT * x) / _SOFT


def head_surface(d):
    """d (n, 3) unit directions from the head's centre -> (n, 3) points on the head: an ellipsoid
    skull with a narrower jaw and chin, brow, eye sockets, nose and lips."""
    y, z = d[:, 1], d[:, 2]
    p = d * HEAD_RADII
    low = _smooth_step((-y - 0.35) / 0.18)          # the jaw, below the cheekbones
    p[:, 0] *= 1.0 - 0.3 * low
    p[:, 2] *= 1.0 - np.where(z < 0, 0.45, 0.12) * low
    p[:, 2] *= 1.0 + 0.06 * _smooth_step(-z / 0.2) * _smooth_step((y + 0.2) / 0.15)  # fuller back of the skull

    def bump(cx, cy, cz, w, amp):
        c = normalize(np.array([cx, cy, cz]))
        return amp * np.exp(-((d - c) ** 2).sum(axis=1) / (2 * w * w))

    radial = (bump(0, -0.12, 1, 0.07, 2.1) + bump(0, -0.3, 1, 0.06, 0.9)    # nose, tip
              + bump(0.3, 0.22, 0.95, 0.12, 0.6) + bump(-0.3, 0.22, 0.95, 0.12, 0.6)  # brow
              - bump(0.33, 0.08, 0.94, 0.09, 0.9) - bump(-0.33, 0.08, 0.94, 0.09, 0.9)  # eye sockets
              + bump(0, -0.52, 0.86, 0.07, 0.6) + bump(0, -0.78, 0.62, 0.12, 0.9))    # lips, chin
    return p + radial[:, None] * d


def _sphere_grid(n_lat, n_lon):
    """Directions on a lat-long grid and its quads: (dirs (V, 3), quads (Q, 4)); rows run top to bottom."""
    lat = np.linspace(np.pi / 2, -np.pi / 2, n_lat)
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    dirs = np.stack([np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)], axis=-1).reshape(-1, 3)
    idx = np.arange(n_lat * n_lon).reshape(n_lat, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    quads = np.stack([idx[:-1], idx[1:], nxt[1:], nxt[:-1]], axis=-1).reshape(-1, 4)
    return dirs, quads


def hairline(d):
    """(n,) True where hair grows: above a hairline at the forehead, over the ears, down to the nape."""
    phi = np.arctan2(d[:, 0], d[:, 2])  # 0 at the front
    h = 0.3 - 0.8 * ((1.0 - np.cos(phi)) / 2.0) ** 1.5
    ear = np.exp(-((np.abs(d[:, 0]) - 0.98) ** 2) / 0.01 - (d[:, 1] + 0.05) ** 2 / 0.06)
    return (d[:, 1] > h) & (ear < 0.5)


def scalp_uv(d):
    """(n, 2) st: the azimuthal projection around the crown (a disc, no seam over the scalp)."""
    polar = np.arccos(np.clip(d[:, 1], -1, 1)) / np.pi * 0.5
    phi = np.arctan2(d[:, 0], d[:, 2])
    return np.stack([0.5 + polar * np.sin(phi), 0.5 + polar * np.cos(phi)], axis=1)


def _fibonacci(n):
    golden = np.pi * (3.0 - np.sqrt(5.0))
    i = np.arange(n) + 0.5
    y = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - y * y)
    return np.stack([r * np.sin(golden * i), y, r * np.cos(golden * i)], axis=1)


def root_dirs(count, seed=None, jitter=0.0):
    """`count` unit directions inside the hairline, evenly spread (Fibonacci lattice)."""
    frac = hairline(_fibonacci(20000)).mean()
    d = _fibonacci(int(count / frac * 1.03) + 16)
    if jitter:
        d = normalize(d + np.random.default_rng(seed).normal(scale=jitter, size=d.shape))
    d = d[hairline(d)]
    return d[np.sort(np.random.default_rng(0).permutation(len(d))[:count])]


def parted(d):
    """(n,) True where the side parting divides the hair: on top of the head, from the hairline at
    the front back to the crown."""
    return (d[:, 1] > 0.55) & (d[:, 2] > -0.25)


def comb(d):
    """(n, 3) the direction hair leaves each root in: away from the side parting (x = PART_X) over
    the top and sides, back over the crown, down at the back; smooth except across the parting."""
    p = head_surface(d)
    front = _smooth_step(d[:, 2] / 0.3)
    # The parting runs from the front to the crown only: there the hair is combed away from it
    # (a sign step); behind the crown the side push fades smoothly through x = PART_X, so the hair
    # at the back falls as one sheet (no gap down the back).
    side = np.where(parted(d), np.where(p[:, 0] >= PART_X, 1.0, -1.0), np.tanh((p[:, 0] - PART_X) / 4.0))
    v = (side[:, None] * np.array([1.0, 0.0, 0.0]) * (0.3 + SWEEP[0] * front)[:, None]
         + np.array([0.0, 0.0, -1.0]) * (0.15 + SWEEP[1] * front)[:, None]
         + np.array([0.0, -0.6, 0.0]) * (1.0 - SWEEP[2] * front)[:, None])
    n = normalize(p / HEAD_RADII ** 2)
    v = v - (v * n).sum(axis=1, keepdims=True) * n
    return normalize(v + (0.35 - SWEEP[3] * front)[:, None] * n)


def _push_head(p, angle, clearance):
    """Move points (n, 3) out of the (turned) head's ellipsoid grown by clearance (n,), smoothly."""
    R = _rot_y(angle)
    local = (p - HEAD_PIVOT) @ R + HEAD_PIVOT  # into head space (R orthonormal: p @ R = R^T p)
    q = np.sqrt(((local / (HEAD_RADII + clearance[:, None])) ** 2).sum(axis=1))
    r = np.linalg.norm(local, axis=1) / np.maximum(q, 1e-9)  # distance to the shell along the ray
    grown = q + _softplus((1.0 - q) * r) / np.maximum(r, 1e-9)
    local = local * (grown / np.maximum(q, 1e-9))[:, None]
    return (local - HEAD_PIVOT) @ R.T + HEAD_PIVOT


def _push_body(p, clearance, lift=0.0):
    """Move points (n, 3) out of the neck (below NECK's height) and the shoulders (risen by
    lift cm), smoothly."""
    radius, zc, below = NECK
    v = np.stack([p[:, 0], np.zeros(len(p)), p[:, 2] - zc], axis=1)
    dist = np.maximum(np.linalg.norm(v, axis=1), 1e-6)
    w = _smooth_step((below - p[:, 1]) / 1.0)
    p = p + (w * _softplus(radius + clearance - dist) / dist)[:, None] * v
    radius, yc, zc, zs, _ = SHOULDERS
    v = np.stack([np.zeros(len(p)), p[:, 1] - yc - lift, (p[:, 2] - zc) / zs], axis=1)  # in the unflattened cylinder
    dist = np.maximum(np.linalg.norm(v, axis=1), 1e-6)
    v = v * (_softplus(radius + clearance / zs - dist) / dist)[:, None]
    return p + v * np.array([0.0, 1.0, zs])


def shoulder_distance(points, lift=0.0):
    """points (n, 3) -> (n,) distance (cm, approximate: in the unflattened frame) outside the
    shoulders' capsule (risen by lift cm), negative inside."""
    radius, yc, zc, zs, half = SHOULDERS
    v = np.stack([points[:, 0] - np.clip(points[:, 0], -half, half), points[:, 1] - yc - lift,
                  (points[:, 2] - zc) / zs], 1)
    return np.linalg.norm(v, axis=1) - radius


def walk(dirs, lengths, cvs, angle=0.0, head_clear=None, body_clear=None, wave=None):
    """The groom: each hair leaves its root along `comb`, runs over the head and falls under gravity
    onto the neck and shoulders, kept out of them by smooth pushes (a cheap stand-in for a sim).

    dirs (n, 3) root directions, lengths (n,), angle: the head's turn (degrees, scalar);
    head_clear / body_clear (n,) clearances; wave (n, 2): (amplitude cm, phase) of a
    wave across each hair -> (n, cvs, 3) points. One step per CV, vectorized over the hairs.
    """
    n = len(dirs)
    head_clear = np.full(n, HEAD_CLEARANCE[0]) if head_clear is None else head_clear
    body_clear = np.full(n, BODY_CLEARANCE[0]) if body_clear is None else body_clear
    R = _rot_y(angle)
    root = (head_surface(dirs) - HEAD_PIVOT) @ R.T + HEAD_PIVOT
    direction = comb(dirs) @ R.T
    seg = np.broadcast_to(np.asarray(lengths, dtype=np.float64) / (cvs - 1), (n,))[:, None]
    out = np.empty((n, cvs, 3))
    out[:, 0] = root
    p = root
    down = np.array([0.0, -1.0, 0.0])
    radius, yc, zc = SHOULDERS[0], SHOULDERS[1], SHOULDERS[2]
    for i in range(1, cvs):  # one step per CV along the hair (vectorized over all hairs)
        # Near the shoulders' top a hair slides off forward or backward (whichever side of their
        # axis it is on) and loses its sideways run: it drapes over them, not out along them.
        on = (_smooth_step((yc + radius + 3.0 - p[:, 1]) / 1.5)
              * np.exp(-(np.maximum(shoulder_distance(p), 0.0) / 3.0) ** 2))[:, None]
        slide = np.tanh((p[:, 2] - zc) / 1.5)[:, None] * np.array([0.0, 0.0, 1.0])
        direction = direction * (1.0 - 0.6 * on * np.array([1.0, 0.0, 0.0])) + 0.5 * on * slide
        # Combed back off the face: over the forehead and temples (in front of the ears, above the
        # jaw) the hair lies on the head and runs back; it falls once it is behind the ears. Render
        # hairs lie further out than their guides (clearance, wave): up to 1.3 x the skull's radii
        # they lie back too (not down in front of the ear, onto the shoulders' end, 8 cm from them).
        near = np.sqrt((((p - HEAD_PIVOT * [1, 0, 0]) / HEAD_RADII) ** 2).sum(axis=1))
        lie = (_smooth_step((p[:, 2] - FACE_CLEAR) / 1.5) * _smooth_step((p[:, 1] + 4.0) / 1.5)
               * _smooth_step((1.3 - near) / 0.05))
        direction = normalize(direction + ((0.25 + 0.02 * i) * (1.0 - 0.9 * lie))[:, None] * down
                              - (0.3 * lie)[:, None] * normalize(p))
        q = p + seg * direction
        q = _push_body(_push_head(q, angle, head_clear), body_clear)
        q = p + seg * normalize(q - p)  # keep the segment's length ...
        q = _push_body(_push_head(q, angle, head_clear), body_clear)  # ... and end clear of the body
        direction = normalize(q - p)
        out[:, i] = p = q
    if wave is not None:
        u = np.linspace(0.0, 1.0, cvs)[None, :]
        t = np.gradient(out, axis=1)
        side = normalize(np.cross(t, np.array([0.0, 0.0, 1.0])) + np.cross(t, np.array([1.0, 0.0, 0.0])) * 0.3)
        amp = wave[:, :1] * u ** 1.2
        out = out + (amp * np.sin(2 * np.pi * 2.5 * u + wave[:, 1:]))[..., None] * side
    return out


def animate(rest, angle, lag, lift=0.0):
    """The guides at a frame: the rest groom (n, cvs, 3) turned with the head by `angle` degrees
    about the neck's vertical, each CV further by lag (n, cvs) degrees (the follow-through), less
    where it lies at the shoulders' height, then pushed out of the turned head and the body (its
    shoulders risen by lift cm).
    Smooth in angle and lag: C-infinity in the frame."""
    n, cvs, _ = rest.shape
    radius, yc, zc, zs, _ = SHOULDERS
    # Hair lying at the shoulders' height does not turn (it rests on them): a turned point must
    # never cross the shoulders' axis, where the push out of them would flip sides. Behind the
    # shoulders it swings sideways instead, by the arc the turn would give it: a move along the
    # shoulders' axis never crosses it, and the hanging ends part as their guides' springs differ.
    held = 1.0 - np.exp(-((rest[..., 1] - yc) / (radius + 2.0)) ** 4)
    behind = _smooth_step((zc - radius * zs - 1.0 - rest[..., 2]) / 1.5) * (1.0 - held)
    turn = angle + lag
    R = _rot_y(held * turn).reshape(-1, 3, 3)
    p = np.einsum("nij,nj->ni", R, rest.reshape(-1, 3) - HEAD_PIVOT) + HEAD_PIVOT
    arm = np.hypot(rest[..., 0] - HEAD_PIVOT[0], rest[..., 2] - HEAD_PIVOT[2])
    p[:, 0] -= (behind * SWING * np.radians(turn) * arm).reshape(-1)
    p = _push_head(p, angle, np.full(len(p), HEAD_CLEARANCE[0]))
    p = _push_body(p, np.full(len(p), BODY_CLEARANCE[0]), lift)
    return p.reshape(n, cvs, 3)


def spring_groups(dirs):
    """(n,) each guide's follow-through spring (an index into OMEGA): the same for every guide in a
    strip of the scalp from the crown down (STRIPS strips around the head), neighbouring strips far
    apart in frequency. The hair of a strip swings as one lock, so in the whip the sheet parts along
    the strips' borders (and interpolation, unbroken, stretches across the gaps)."""
    phi = np.arctan2(dirs[:, 0], dirs[:, 2]) + np.pi
    strip = np.minimum((phi / (2 * np.pi) * STRIPS).astype(np.int64), STRIPS - 1)
    order = np.array([0, 4, 1, 6, 2, 7, 3, 5])
    return order[strip % len(order)]


def guides_at(rest, groups, frames):
    """The guides (F, n, cvs, 3) at `frames` (multiples of 1/8): `animate` with the head's angle and
    each guide's follow-through: a damped spring of frequency OMEGA[groups] (n,), its lag growing
    along the hair (REACH), so the roots follow the head and the lengths trail, overshoot, settle."""
    frames = np.asarray(frames, dtype=np.float64)
    spring = follow_through(frames, OMEGA)  # (len(OMEGA), F) degrees
    u = np.linspace(0.0, 1.0, rest.shape[1])
    reach = REACH * _smooth_step((u - 0.3) / 0.1) * u ** 1.2
    out = np.empty((len(frames),) + rest.shape)
    for j, f in enumerate(frames):
        angle = float(head_angle(f))
        out[j] = animate(rest, angle, (spring[groups, j] - angle)[:, None] * reach[None, :], float(shoulder_lift(f)))
    return out


def clump_values(rest, clump_id, centres):
    """(n, cvs) each guide CV's clumpValue: CLUMP_VALUE, faded out smoothly (by the rest pose)
    - where the guide lies on the shoulders, so that no clump pulls a guide through them (hair
      above and below them clumps fully);
    - where the guide lies more than CLUMP_APART from its clump curve's CV: at the front, either
      side of the middle, the hair of one clump runs back over both sides of the head, and a pull
      16 cm across the crown lifts a wisp out of the sheet."""
    shoulders = 1.0 - np.exp(-(shoulder_distance(rest.reshape(-1, 3)).reshape(rest.shape[:2]) / 3.0) ** 2)
    apart = np.linalg.norm(rest - rest[np.asarray(centres)[clump_id]], axis=2)
    return CLUMP_VALUE * shoulders * (1.0 - _smooth_step((apart - CLUMP_APART) / 1.0))


def _head_mesh(n_lat=96, n_lon=128):
    dirs, quads = _sphere_grid(n_lat, n_lon)
    # The poles are rows of coincident points: keep them (the quads there are degenerate, harmless).
    return head_surface(dirs), dirs, quads


def _ellipsoid(centre, radii, n_lat=16, n_lon=24):
    dirs, quads = _sphere_grid(n_lat, n_lon)
    return centre + dirs * radii, quads


def _tube(radius, y0, y1, zc, around=40, rings=12):
    a = np.linspace(0, 2 * np.pi, around, endpoint=False)
    y = np.linspace(y0, y1, rings)
    pts = np.stack([np.tile(radius * np.sin(a), rings), np.repeat(y, around), np.tile(zc + radius * np.cos(a), rings)],
                   axis=1)
    idx = np.arange(rings * around).reshape(rings, around)
    nxt = np.roll(idx, -1, axis=1)
    return pts, np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], axis=-1).reshape(-1, 4)


def _camera(stage, path, eye, target, focal=50.0, near=1.0):
    cam = UsdGeom.Camera.Define(stage, path)
    view = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*eye), Gf.Vec3d(*target), Gf.Vec3d(0, 1, 0))
    cam.AddTransformOp().Set(view.GetInverse())
    cam.CreateFocalLengthAttr(focal)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(near, 10000.0))
    return cam


def _quads_mesh(stage, path, points, quads, color):
    return _mesh(stage, path, points, np.full(len(quads), 4), quads.reshape(-1), color)


def build(folder, hairs=HAIRS, hair_cvs=HAIR_CVS, guides=GUIDES, guide_cvs=GUIDE_CVS, clump_count=CLUMPS, seed=5):
    """Write the character shot into `folder`; returns the path of shot.usda."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    frames = np.arange(FRAMES[0], FRAMES[1] + 1)

    guide_dirs = root_dirs(guides)
    n_guides = len(guide_dirs)
    guide_lengths = HAIR_LENGTH * (0.8 + 0.2 * _smooth_step(-guide_dirs[:, 2] / 0.4))  # longer at the back
    guide_rest = walk(guide_dirs, guide_lengths, guide_cvs)
    hair_dirs = root_dirs(hairs, seed=seed, jitter=0.004)[:hairs]
    # Each render hair is as long as the guides around it (the nearest guide's length), +- 3%.
    nearest = np.argmax(hair_dirs @ guide_dirs.T, axis=1) if len(hair_dirs) * n_guides < 4e7 else None
    base_len = guide_lengths[nearest] if nearest is not None else HAIR_LENGTH
    hair_rest = walk(hair_dirs, base_len * rng.uniform(0.97, 1.0, len(hair_dirs)), hair_cvs,
                     head_clear=HEAD_CLEARANCE[1] + rng.uniform(0.0, 0.5, len(hair_dirs)),
                     body_clear=BODY_CLEARANCE[1] + rng.uniform(0.0, 0.6, len(hair_dirs)),
                     wave=np.stack([rng.uniform(0.1, 0.45, len(hair_dirs)), rng.uniform(0, 2 * np.pi, len(hair_dirs))], 1))

    # Clumps over the scalp: clump curves spread over the guide roots, each guide in the clump of
    # the curve nearest over the connectivity mesh (so no clump reaches across the parting).
    guide_roots = guide_rest[:, 0]
    triangles = connectivity.triangulate_roots(guide_roots, scalp_uv(guide_dirs))
    # Clumps never span the parting: each side of it gets its own clump curves.
    side = head_surface(guide_dirs)[:, 0] >= PART_X
    clump_id = np.empty(n_guides, dtype=np.int64)
    centres = []
    for s in (False, True):
        idx = np.flatnonzero(side == s)
        local = np.full(n_guides, -1)
        local[idx] = np.arange(len(idx))
        tri = local[triangles]
        tri = tri[(tri >= 0).all(axis=1)]
        count = max(1, round(clump_count * len(idx) / n_guides))
        c = clumps.farthest_point_sample(guide_roots[idx], count)
        clump_id[idx] = clumps.assign_to_nearest(guide_roots[idx], tri, c) + sum(len(x) for x in centres)
        centres.append(idx[c])
    centres = np.concatenate(centres)

    geo = Sdf.Layer.CreateNew(str(folder / "shot_geo.usdc"))
    stage = Usd.Stage.Open(geo)
    UsdGeom.Xform.Define(stage, "/Shot")
    UsdGeom.Xform.Define(stage, "/Shot/Char")
    UsdGeom.Xform.Define(stage, "/Shot/Char/Body")
    head = UsdGeom.Xform.Define(stage, "/Shot/Char/Body/Head")
    head.AddTranslateOp(opSuffix="pivot").Set(Gf.Vec3d(*HEAD_PIVOT))
    rot = head.AddRotateYOp()
    head.AddTranslateOp(opSuffix="pivot", isInverseOp=True)
    for f in frames:
        rot.Set(float(head_angle(f)), float(f))

    hpts, hdirs, hquads = _head_mesh()
    _quads_mesh(stage, "/Shot/Char/Body/Head/Face", hpts, hquads, (0.8, 0.64, 0.56))
    keep = hairline(hdirs)
    # The scalp: the head's quads with a corner inside the hairline, a little out of the skin.
    sq = hquads[keep[hquads].any(axis=1)]
    used, inverse = np.unique(sq, return_inverse=True)
    scalp = _quads_mesh(stage, "/Shot/Char/Body/Head/Scalp", hpts[used] + 0.05 * hdirs[used],
                        inverse.reshape(-1, 4), (0.62, 0.48, 0.42))
    UsdGeom.PrimvarsAPI(scalp).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray.FromNumpy(scalp_uv(hdirs[used]).astype(np.float32)))
    for side in (1.0, -1.0):
        name = "EarL" if side > 0 else "EarR"
        pts, quads = _ellipsoid(np.array([side * 7.3, -0.8, -0.6]), np.array([1.1, 3.0, 1.9]))
        _quads_mesh(stage, f"/Shot/Char/Body/Head/{name}", pts, quads, (0.8, 0.62, 0.55))
    npts, nquads = _tube(NECK[0], -3.0, SHOULDERS[1], NECK[1])
    _quads_mesh(stage, "/Shot/Char/Body/Neck", npts, nquads, (0.8, 0.64, 0.56))
    radius, yc, zc, zs, half = SHOULDERS
    cpts, ccounts, cidx = capsule(radius=radius, half=half)
    cpts = cpts * [1.0, 1.0, zs] + [0.0, yc, zc]
    shoulders = _mesh(stage, "/Shot/Char/Body/Shoulders", cpts, ccounts, cidx, (0.42, 0.45, 0.55))
    up = shoulders.AddTranslateOp()
    for f in frames:
        up.Set(Gf.Vec3d(0.0, float(shoulder_lift(f)), 0.0), float(f))

    UsdGeom.Scope.Define(stage, "/Shot/Sim")
    gcurves = _curves(stage, "/Shot/Sim/Guides", guide_rest, 0.08, (0.9, 0.3, 0.1))
    gcurves.CreatePurposeAttr(UsdGeom.Tokens.guide)
    gpts = gcurves.GetPointsAttr()
    groups = spring_groups(guide_dirs)
    for f, moved in zip(frames, guides_at(guide_rest, groups, frames)):
        gpts.Set(Vt.Vec3fArray.FromNumpy(moved.reshape(-1, 3).astype(np.float32)), float(f))
    gprim = gcurves.GetPrim()
    gprim.ApplyAPI(tokens.GUIDES_API)
    pv = UsdGeom.PrimvarsAPI(gprim)
    pv.CreatePrimvar(tokens.CLUMP_ID.removeprefix("primvars:"), Sdf.ValueTypeNames.IntArray,
                     UsdGeom.Tokens.uniform).Set(Vt.IntArray.FromNumpy(clump_id.astype(np.int32)))
    gprim.CreateAttribute(tokens.CLUMP_CURVES, Sdf.ValueTypeNames.IntArray).Set(
        Vt.IntArray.FromNumpy(centres.astype(np.int32)))
    pv.CreatePrimvar(tokens.CLUMP_VALUE.removeprefix("primvars:"), Sdf.ValueTypeNames.FloatArray,
                     UsdGeom.Tokens.vertex).Set(Vt.FloatArray.FromNumpy(
                         clump_values(guide_rest, clump_id, centres).reshape(-1).astype(np.float32)))
    pv.CreatePrimvar(tokens.CLUMP_FALLOFF.removeprefix("primvars:"), Sdf.ValueTypeNames.FloatArray,
                     UsdGeom.Tokens.constant).Set(Vt.FloatArray([CLUMP_FALLOFF]))

    hair = _curves(stage, "/Shot/Char/Body/Head/Hair", hair_rest, HAIR_WIDTH[0], (0.5, 0.32, 0.17))
    # Thin strands tapering to the tip, each a little thicker or thinner than the next (per CV:
    # Blender 5.0's USD importer also misreads a constant width, see docs/gallery.md).
    u = np.linspace(0.0, 1.0, hair_cvs)
    taper = HAIR_WIDTH[0] + (HAIR_WIDTH[1] - HAIR_WIDTH[0]) * u ** 1.5
    widths = rng.uniform(0.8, 1.2, len(hair_rest))[:, None] * taper[None, :]
    hair.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(widths.reshape(-1).astype(np.float32)))
    hair.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    hprim = hair.GetPrim()
    hprim.ApplyAPI(tokens.INTERPOLATION_API)
    hprim.CreateRelationship(tokens.GUIDES).SetTargets([gprim.GetPath()])
    hprim.CreateRelationship(tokens.SCALP).SetTargets([scalp.GetPath()])
    hprim.CreateRelationship(tokens.COLLIDERS).SetTargets([Sdf.Path("/Shot/Char/Body/Shoulders")])
    hprim.CreateAttribute(tokens.BREAK_MIN, Sdf.ValueTypeNames.Float).Set(BREAK_DISTANCE[0])
    hprim.CreateAttribute(tokens.BREAK_MAX, Sdf.ValueTypeNames.Float).Set(BREAK_DISTANCE[1])

    shot = _write_layers(folder, stage)
    _cameras(shot)
    return shot


def _cameras(shot_path):
    """Author the cameras in the root layer shot.usda (small, text)."""
    stage = Usd.Stage.Open(str(shot_path))
    UsdGeom.Scope.Define(stage, "/Shot/Cams")
    _camera(stage, "/Shot/Cams/Front", (42.0, 2.0, 68.0), (0.0, -8.0, 0.0), focal=50.0)  # three-quarter front
    _camera(stage, "/Shot/Cams/Back", (-24.0, -6.0, -82.0), (0.0, -14.0, -3.0), focal=50.0)
    _camera(stage, "/Shot/Cams/BackLow", (-12.0, -30.0, -72.0), (0.0, -30.0, -8.0), focal=60.0)  # the hanging ends
    _camera(stage, "/Shot/Cams/BackMid", (-12.0, -15.5, -72.0), (0.0, -15.5, -8.0), focal=60.0)  # the lengths, tips cut
    _camera(stage, "/Shot/Cams/Shoulder", (20.0, 14.0, 34.0), (7.0, -17.0, 0.0), focal=45.0)
    eye = (60.0, -16.0, -1.0)
    _camera(stage, "/Shot/Cams/Section", eye, (0.0, -17.0, -1.0), focal=60.0, near=eye[0] - SECTION_X)
    stage.GetRootLayer().Save()
