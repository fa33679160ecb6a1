"""The pop measure on sequences whose pops are known."""

import numpy as np

from usdhair.kernels.temporal import accelerations, pop_report


def swing(frames, fps_scale=1.0, n=50, seed=0):
    """(frames, n, 3) points moving smoothly (C-infinity) in time."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / (24.0 * fps_scale)
    base = rng.normal(size=(1, n, 3))
    phase = base[..., :1]
    return base + np.concatenate([np.sin(2 * t + phase), np.cos(3 * t + phase), 0.5 * t * t + 0 * phase], axis=2)


def test_accelerations_are_second_differences():
    seq = np.zeros((4, 1, 3))
    seq[:, 0, 0] = [0.0, 1.0, 4.0, 9.0]  # x = f^2: second difference 2 everywhere
    np.testing.assert_allclose(accelerations(seq), [[2.0], [2.0]])
    assert accelerations(seq[:2]).shape == (0, 1)


def test_smooth_motion_has_no_pops_at_24_and_96_fps():
    for scale in (1.0, 4.0):
        guides = swing(24 * int(scale), scale, seed=1)
        hairs = swing(24 * int(scale), scale, n=200, seed=2)
        report = pop_report(hairs, guides)
        assert report["pops"] == 0 and report["worst"] is None
        assert 0 < report["ratio"] < 5


def test_a_jump_pops_and_the_reference_excuses_what_it_shares():
    guides = swing(30, seed=1)
    hairs = swing(30, n=100, seed=2)
    jumped = hairs.copy()
    jumped[12:, 7] += [0.5, 0.0, 0.0]  # CV 7 jumps between frames 11 and 12
    report = pop_report(jumped, guides)
    assert report["pops"] == 2 and report["pop_cvs"] == 1 and report["pop_frames"] == [11, 12]
    assert report["worst"][1] == 7 and report["ratio"] > 5
    assert pop_report(jumped, guides, reference_seq=jumped)["pops"] == 0  # the jump is there with the control off too
    assert pop_report(jumped, guides, reference_seq=hairs)["pops"] == 2


def test_static_guides_still_measure_pops():
    guides = np.zeros((10, 4, 3))
    hairs = np.zeros((10, 3, 3))
    hairs[:, 0, 0] = np.linspace(0, 1, 10)  # constant velocity: no acceleration
    assert pop_report(hairs, guides)["pops"] == 0
    hairs[5:, 1, 1] = 1.0
    assert pop_report(hairs, guides)["pops"] == 2


def test_the_stream_reports_what_the_whole_sequence_does():
    from usdhair.kernels.temporal import PopStream

    guides = swing(30, seed=1)
    hairs = swing(30, n=100, seed=2)
    jumped = hairs.copy()
    jumped[12:, 7] += [0.5, 0.0, 0.0]
    for reference in (None, hairs, jumped):
        stream = PopStream(guides)
        for f in range(len(jumped)):
            stream.add(jumped[f], None if reference is None else reference[f])
        got, want = stream.report(), pop_report(jumped, guides, reference)
        assert got["pops"] == want["pops"] and got["pop_frames"] == want["pop_frames"]
        assert got["worst"] == want["worst"]
        np.testing.assert_allclose(got["ratio"], want["ratio"], rtol=1e-6)
