import math

import numpy as np
import pytest

from rbpf import motion


def test_decompose_apply_roundtrip():
    rng = np.random.default_rng(0)
    for _ in range(300):
        a = rng.uniform(-5, 5, 3)
        b = rng.uniform(-5, 5, 3)
        a[2] = motion.wrap(a[2])
        b[2] = motion.wrap(b[2])
        r1, t, r2 = motion.decompose(*a, *b)
        x, y, th = motion.apply(*a, r1, t, r2)
        np.testing.assert_allclose([x, y], b[:2], atol=1e-9)
        assert abs(motion.wrap(th - b[2])) < 1e-9


def test_backwards_motion_is_negative_translation():
    r1, t, r2 = motion.decompose(0, 0, 0, -1.0, 0, 0)
    assert t == pytest.approx(-1.0) and abs(r1) < 1e-12 and abs(r2) < 1e-12


def test_sample_moments_match_the_model():
    n = 200000
    rng = np.random.default_rng(1)
    srr, srt, str_, stt = 0.1, 0.2, 0.1, 0.2
    rot1, trans, rot2 = 0.3, 1.0, -0.2
    noise = rng.standard_normal((n, 3))
    out = motion.sample(np.zeros((n, 3)), rot1, trans, rot2, noise, srr, srt, str_, stt)
    # recover the perturbed increments and compare their moments with the analytic ones
    inc = np.array([motion.decompose(0, 0, 0, *p) for p in out[:20000]])
    s1, st, s2 = motion.sigmas(rot1, trans, rot2, srr, srt, str_, stt)
    for got, want, sd in zip(inc.mean(axis=0), (rot1, trans, rot2), (s1, st, s2)):
        assert abs(got - want) < 4 * sd / math.sqrt(20000)
    np.testing.assert_allclose(inc.std(axis=0), [s1, st, s2], rtol=0.03)
    # the mean end point: E[x] = E[t cos(r1)] with independent Gaussians
    ex = trans * math.cos(rot1) * math.exp(-s1 ** 2 / 2)
    assert out[:, 0].mean() == pytest.approx(ex, abs=5 * out[:, 0].std() / math.sqrt(n))


def test_density_peaks_at_the_odometry_pose():
    rot1, trans, rot2 = 0.1, 0.8, 0.05
    x, y, t = motion.apply(0, 0, 0, rot1, trans, rot2)
    top = motion.log_density(0, 0, 0, x, y, t, rot1, trans, rot2, 0.1, 0.2, 0.1, 0.2)
    assert top == pytest.approx(0.0, abs=1e-9)
    for d in ((0.05, 0, 0), (0, 0.05, 0), (0, 0, 0.05)):
        assert motion.log_density(0, 0, 0, x + d[0], y + d[1], t + d[2], rot1, trans, rot2, 0.1, 0.2, 0.1, 0.2) < top
