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
    guide_acc = accelerations(guides_seq)
    guide_p = float(np.percentile(guide_acc, PERCENTILE)) if guide_acc.size else 0.0
    if atol is None:
        flat = seq.reshape(-1, 3)
        atol = 1e-6 * float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) if flat.size else 0.0
    popping = acc > max(guide_factor * guide_p, atol)
    if reference_seq is not None:
        popping &= acc > own_factor * accelerations(reference_seq)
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
