"""Motion blur settings: the sample times a shutter asks for and the step of the velocities.

No pxr and no arrays: the resolver, the output layer, stitch, plan and check share these
rules. Times are exact fractions (``fractions.Fraction``) so that the same time reached two
ways (frame f's f+0.5 and frame f+1's f+1-0.5) is one time, and a chunk computes bit for bit
the same time codes as the single layer; ``code(t)`` is the time code USD is given.

- ``--shutter=OPEN,CLOSE`` (frames relative to each frame, -1 < OPEN <= 0 <= CLOSE < 1, not
  both 0) and ``--motion-samples N`` (N >= 2, default 2): for every frame f the written
  samples are f and N evenly spaced times from f+OPEN to f+CLOSE.
- ``--velocities``: at every written time t, (P(t+h) - P(t-h)) / 2h x timeCodesPerSecond
  (stage units per second), a central difference of the resolved points. The step h is the
  smallest gap between the written times, taken over consecutive frames too (the offsets mod 1),
  so that t +- h is a written time wherever the sampling allows and its points are reused: 1
  frame without a shutter, 0.25 for ``--shutter=-0.25,0.25`` (samples f-0.25, f, f+0.25;
  evaluations f-0.5 ... f+0.5, four a frame as f+0.5 is f+1-0.5), 0.5 for ``--shutter=0,0.5``
  (every evaluation is a written sample).
"""

import math
from dataclasses import dataclass
from fractions import Fraction

from .errors import UsdHairError

LAYER_KEY = "usdhair"  # customLayerData dictionary of an output layer; its motion entries:
SHUTTER, SAMPLES, VELOCITIES = "shutter", "motionSamples", "velocities"
SHUTTER_FORM = "--shutter=OPEN,CLOSE (with '=': --shutter=-0.25,0.25)"


def code(t):
    """The USD time code of exact time t: an int when whole (as frames have always been written), else a float."""
    return int(t) if t.denominator == 1 else float(t)


@dataclass(frozen=True)
class Motion:
    """What a resolve samples per frame: shutter (open, close) or None, samples N, velocities."""

    shutter: tuple | None = None
    samples: int | None = None
    velocities: bool = False

    @classmethod
    def of(cls, shutter=None, samples=None, velocities=False):
        """Checked settings (UsdHairError naming the option on a bad value)."""
        if samples is not None and shutter is None:
            raise UsdHairError(f"--motion-samples {samples}: needs {SHUTTER_FORM}; the samples are spread over it")
        if shutter is not None:
            if len(shutter) != 2:
                raise UsdHairError(f"--shutter {shutter}: give two numbers, {SHUTTER_FORM}")
            lo, hi = (float(v) for v in shutter)
            shown = f"--shutter={lo:g},{hi:g}"
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise UsdHairError(f"{shown}: not two numbers; write {SHUTTER_FORM}")
            if lo > hi:
                raise UsdHairError(f"{shown}: opens after it closes; OPEN comes first (-1 < OPEN <= 0 <= CLOSE < 1)")
            if abs(lo) >= 1 or abs(hi) >= 1:
                raise UsdHairError(f"{shown}: each end must lie less than a frame from the frame "
                                   "(-1 < OPEN <= 0 <= CLOSE < 1)")
            if lo > 0 or hi < 0:
                raise UsdHairError(f"{shown}: the shutter must hold the frame itself (-1 < OPEN <= 0 <= CLOSE < 1)")
            if lo == hi:
                raise UsdHairError(f"{shown}: a shutter open for no time writes no subframe samples; leave --shutter "
                                   "out (--velocities alone still writes velocities)")
            samples = 2 if samples is None else int(samples)
            if samples < 2:
                raise UsdHairError(f"--motion-samples {samples}: must be at least 2 (the shutter's open and close)")
            shutter = (lo + 0.0, hi + 0.0)  # -0.0 -> 0.0: one spelling of each setting
        return cls(shutter, samples, bool(velocities))

    @property
    def active(self):
        return self.shutter is not None or self.velocities

    @property
    def offsets(self):
        """Sorted exact offsets from each frame of the written samples: 0 and the shutter's N times."""
        found = {Fraction(0)}
        if self.shutter is not None:
            lo, hi = (Fraction(v) for v in self.shutter)
            found.update(lo + (hi - lo) * i / (self.samples - 1) for i in range(self.samples))
        return sorted(found)

    @property
    def step(self):
        """h (exact, in frames): the velocities' central-difference step (see the module doc)."""
        residues = sorted({o - math.floor(o) for o in self.offsets})
        gaps = [b - a for a, b in zip(residues, residues[1:])] + [1 + residues[0] - residues[-1]]
        return min(gaps)

    @property
    def width(self):
        """How long the shutter is open, in frames (0 without one)."""
        return 0.0 if self.shutter is None else self.shutter[1] - self.shutter[0]

    def times(self, frames):
        """Sorted exact times written for the (integer) frames."""
        return [t for t, written in self.schedule(frames) if written]

    def evaluations(self, frames):
        """Sorted exact times the resolver computes for the frames: the written ones and, with velocities,
        each written time +- step."""
        return [t for t, _ in self.schedule(frames)]

    def _shifts(self):
        """Sorted offsets from a frame of every time it asks the resolver for."""
        h = self.step if self.velocities else None
        return sorted({o + d for o in self.offsets for d in ((-h, 0, h) if h else (0,))})

    def span(self, frames):
        """(earliest, latest) exact time the resolver computes for the consecutive frames."""
        shifts = self._shifts()
        return frames[0] + shifts[0], frames[-1] + shifts[-1]

    def is_written(self, t, frames):
        """Whether exact time t is a written sample of the consecutive frames."""
        return any((t - o).denominator == 1 and frames[0] <= t - o <= frames[-1] for o in self.offsets)

    def schedule(self, frames):
        """(t, written) for every time the resolver computes for the consecutive integer frames, in
        increasing order, made as they are asked for (a range of millions of frames costs nothing up
        front): written times and, with velocities, each written time +- step, each once."""
        shifts, pending = self._shifts(), set()
        for f in frames:
            pending.update(f + s for s in shifts)
            ready = sorted(t for t in pending if t < f + 1 + shifts[0])  # no later frame asks for these
            pending.difference_update(ready)
            yield from ((t, self.is_written(t, frames)) for t in ready)
        yield from ((t, self.is_written(t, frames)) for t in sorted(pending))

    def per_second(self, tcps):
        """The factor that turns P(t+h) - P(t-h) into stage units per second."""
        return float(tcps) / float(2 * self.step)

    def layer_data(self):
        """The motion entries of an output layer's customLayerData["usdhair"] ({} when off)."""
        if not self.active:
            return {}
        data = {VELOCITIES: self.velocities}
        if self.shutter is not None:
            data.update({SHUTTER: [float(v) for v in self.shutter], SAMPLES: int(self.samples)})
        return data

    @classmethod
    def from_layer(cls, layer):
        """The settings an output (or stitched) Sdf.Layer was resolved with."""
        data = dict(layer.customLayerData.get(LAYER_KEY, {}))
        shutter = data.get(SHUTTER)
        return cls(None if shutter is None else tuple(float(v) for v in shutter),
                   None if shutter is None else int(data.get(SAMPLES, 2)), bool(data.get(VELOCITIES, False)))

    def argv(self):
        """The resolve options that give these settings (exact: floats as repr)."""
        args = []
        if self.shutter is not None:
            args += [f"--shutter={self.shutter[0]!r},{self.shutter[1]!r}", "--motion-samples", str(self.samples)]
        return args + (["--velocities"] if self.velocities else [])

    def describe(self):
        """'shutter -0.25 to 0.25, 2 samples, velocities' (or 'no motion blur')."""
        if not self.active:
            return "no motion blur"
        parts = [f"shutter {self.shutter[0]:g} to {self.shutter[1]:g}, {self.samples} samples"] if self.shutter else []
        return ", ".join(parts + (["velocities"] if self.velocities else []))

    def check_chunkable(self):
        """Refuse what frame chunks cannot publish: a shutter open longer than a frame interleaves the
        samples of neighbouring frames, so neighbouring chunks' clips would overlap in time."""
        if self.width > 1:
            raise UsdHairError(f"--shutter={self.shutter[0]:g},{self.shutter[1]:g}: open {self.width:g} frames, more "
                               "than one, so neighbouring frame chunks' samples interleave; resolve the shot as one "
                               "layer (without --chunk-size)")
