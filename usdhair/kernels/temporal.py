"""Temporal stability: pops measured on point sequences (DESIGN.md, "Temporal stability").

A pop is a render CV whose acceleration |p(f+1) - 2 p(f) + p(f-1)| at some frame exceeds
both ``guide_factor`` x the guides' 99.9th-percentile acceleration and ``own_factor`` x its
own acceleration in a reference sequence (the same hairs with the control under test off).
A kink (a step in velocity) shows as a ratio that grows with the frame rate; a step in
position as one that grows with its square.
"""

import numpy as np

GUIDE_FACTOR = 5.0
OWN_FACTOR = 3.0
PERCENTILE = 99.9


def accelerations(seq):
    """seq (F, N, 3) positions at F consecutive frames -> (F - 2, N) float64 second-difference norms.

    Row i is the acceleration at frame i + 1 of the sequence. Fewer than 3 frames give (0, N).
    """
    seq = np.asarray(seq, dtype=np.float64)
    if len(seq) < 3:
        return np.zeros((0, seq.shape[1]))
    second = seq[2:] - 2.0 * seq[1:-1] + seq[:-2]
    return np.sqrt((second * second).sum(axis=2))


def pop_report(seq, guides_seq, reference_seq=None, guide_factor=GUIDE_FACTOR, own_factor=OWN_FACTOR, atol=None):
    """Pop statistics of a render point sequence.

    seq (F, N, 3) render CVs over consecutive frames; guides_seq (F, Pg, 3) the guide CVs over the
    same frames; reference_seq (F, N, 3) or None: the same CVs with the control under test off
    (None: only the guide criterion applies); atol: accelerations at or below it never pop
    (default 1e-6 x the diagonal of seq's bounds: float32 noise) ->
    dict with
      guide_p999: the guides' 99.9th-percentile acceleration,
      max_acceleration: the largest render CV acceleration,
      ratio: max_acceleration / guide_p999 (inf when the guides do not accelerate),
      pops: number of (frame, CV) pairs above both thresholds,
      pop_cvs: number of distinct CVs that pop at least once,
      pop_frames: sorted sequence-frame indices (1 .. F-2) where a pop occurs,
      worst: (frame index, CV index) of the largest popping acceleration, or None.
    """
    seq = np.asarray(seq, dtype=np.float64)
    acc = accelerations(seq)
    own = None if reference_seq is None else acc > own_factor * accelerations(reference_seq)
    flat = seq.reshape(-1, 3)
    diagonal = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) if flat.size else 0.0
    return _report(acc, accelerations(guides_seq), own, diagonal, guide_factor, atol)


def _report(acc, guide_acc, own, diagonal, guide_factor, atol):
    """pop_report's dict from acc (F-2, N), guide_acc, own (F-2, N) bool or None, the bounds' diagonal."""
    guide_p = float(np.percentile(guide_acc, PERCENTILE)) if guide_acc.size else 0.0
    if atol is None:
        atol = 1e-6 * diagonal
    popping = acc > max(guide_factor * guide_p, atol)
    if own is not None:
        popping &= own
    max_acc = float(acc.max(initial=0.0))
    frames, cvs = np.nonzero(popping)
    worst = None
    if len(frames):
        k = int(np.argmax(acc[frames, cvs]))
        worst = (int(frames[k]) + 1, int(cvs[k]))
    return {
        "guide_p999": guide_p,
        "max_acceleration": max_acc,
        "ratio": max_acc / guide_p if guide_p > 0 else float("inf") if max_acc > 0 else 0.0,
        "pops": int(popping.sum()),
        "pop_cvs": int(len(np.unique(cvs))),
        "pop_frames": sorted({int(f) + 1 for f in frames}),
        "worst": worst,
    }


class PopStream:
    """pop_report, fed one frame at a time (a shot's render sequence need not fit in memory twice).

    guides_seq (F, Pg, 3) the guides over the frames to come (small, so given whole); then add(points,
    reference) per frame in order, points and reference (N, 3) (reference None: guide criterion only,
    on every frame); report() -> pop_report's dict for the frames added. Keeps three frames of each
    sequence and, per frame, the accelerations as float32 and the own-criterion mask.
    """

    def __init__(self, guides_seq, guide_factor=GUIDE_FACTOR, own_factor=OWN_FACTOR, atol=None):
        self.guide_acc = accelerations(guides_seq)
        self.guide_factor, self.own_factor, self.atol = guide_factor, own_factor, atol
        self.window, self.ref_window = [], []
        self.acc, self.own = [], []
        self.lo = self.hi = None

    def add(self, points, reference=None):
        points = np.asarray(points, dtype=np.float64)
        self.lo = points.min(axis=0) if self.lo is None else np.minimum(self.lo, points.min(axis=0))
        self.hi = points.max(axis=0) if self.hi is None else np.maximum(self.hi, points.max(axis=0))
        self.window = (self.window + [points])[-3:]
        if reference is not None:
            self.ref_window = (self.ref_window + [np.asarray(reference, dtype=np.float64)])[-3:]
        if len(self.window) == 3:
            acc = accelerations(np.stack(self.window))[0]
            self.acc.append(acc.astype(np.float32))
            if reference is not None:
                self.own.append(acc > self.own_factor * accelerations(np.stack(self.ref_window))[0])

    def report(self):
        n = len(self.acc)
        acc = np.stack(self.acc).astype(np.float64) if n else np.zeros((0, 0))
        own = np.stack(self.own) if self.own and len(self.own) == n else None
        diagonal = float(np.linalg.norm(self.hi - self.lo)) if self.lo is not None else 0.0
        return _report(acc, self.guide_acc, own, diagonal, self.guide_factor, self.atol)


def central_difference(later, earlier, per_second, out):
    """Velocities from the points h after and h before a time: (later - earlier) x per_second into out.

    later, earlier, out: (N, 3) float32; per_second: 1 / (2h) x timeCodesPerSecond (stage units per
    second from units per 2h time codes). Returns out."""
    np.subtract(later, earlier, out=out)
    out *= np.float32(per_second)
    return out
