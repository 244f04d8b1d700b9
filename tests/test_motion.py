import math

import numpy as np
import pytest

from rbpf import motion



def _sample(poses, inc, noise, srr, srt, str_, stt, model):
    """Every pose moved by the one increment ``inc``, perturbed with ``noise``."""
    return motion.sample_each(poses, np.tile(np.asarray(inc, dtype=np.float64), (poses.shape[0], 1)), noise, srr,
                              srt, str_, stt, model, motion.SIGMA_FLOOR, motion.SIGMA_FLOOR)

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
    out = _sample(np.zeros((n, 3)), (rot1, trans, rot2), noise, srr, srt, str_, stt, motion.PR)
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
    top = motion.log_density(0, 0, 0, x, y, t, (rot1, trans, rot2), motion.noise(0.1, 0.2, 0.1, 0.2, motion.PR))
    assert top == pytest.approx(0.0, abs=1e-9)
    for d in ((0.05, 0, 0), (0, 0.05, 0), (0, 0, 0.05)):
        assert motion.log_density(0, 0, 0, x + d[0], y + d[1], t + d[2], (rot1, trans, rot2),
                                  motion.noise(0.1, 0.2, 0.1, 0.2, motion.PR)) < top


def test_local_model_sample_moments_match_the_model():
    n = 200000
    rng = np.random.default_rng(2)
    srr, srt, str_, stt = 0.1, 0.2, 0.1, 0.2
    start = np.array([1.0, -2.0, 0.7])
    inc = (0.4, 0.05, 0.3)                        # forward, left, turn in the start pose's frame
    out = _sample(np.tile(start, (n, 1)), inc, rng.standard_normal((n, 3)), srr, srt, str_, stt, motion.LOCAL)
    got = np.array([motion.local_delta(*start, *p) for p in out[:40000]])
    sx, sy, st = motion.local_sigmas(*inc, srr, srt, str_, stt)
    # the analytic standard deviations, written out: srr|dx| + str|dth| + 0.3 srr|dy| and so on
    assert sx == pytest.approx(0.1 * 0.4 + 0.1 * 0.3 + 0.03 * 0.05 + motion.SIGMA_FLOOR)
    assert sy == pytest.approx(0.1 * 0.05 + 0.1 * 0.3 + 0.03 * 0.4 + motion.SIGMA_FLOOR)
    assert st == pytest.approx(0.2 * 0.3 + 0.2 * math.hypot(0.4, 0.05) + motion.SIGMA_FLOOR)
    for d, (want, sd) in enumerate(zip(inc, (sx, sy, st))):
        assert abs(got[:, d].mean() - want) < 4 * sd / math.sqrt(got.shape[0])
    np.testing.assert_allclose(got.std(axis=0), [sx, sy, st], rtol=0.02)
    assert abs(np.corrcoef(got.T)[0, 1]) < 0.02


def test_local_density_is_the_gaussian_of_the_local_increment():
    srr, srt, str_, stt = 0.1, 0.2, 0.1, 0.2
    start = (0.5, 0.5, -1.0)
    inc = motion.local_delta(*start, 1.0, 0.2, -0.6)
    sx, sy, st = motion.local_sigmas(*inc, srr, srt, str_, stt)
    q = (1.03, 0.18, -0.58)
    d = motion.local_delta(*start, *q)
    want = -0.5 * (((d[0] - inc[0]) / sx) ** 2 + ((d[1] - inc[1]) / sy) ** 2 + ((d[2] - inc[2]) / st) ** 2)
    assert motion.log_density(*start, *q, tuple(inc), motion.noise(srr, srt, str_, stt, motion.LOCAL)) == pytest.approx(want)


def test_turning_in_place_does_not_rule_out_a_small_sideways_error():
    # why the local model is the default: turning in place with 5 mm of translation, a mode 2 cm to the side
    # of the odometry pose is 30+ standard deviations off in the PR model (its rot1 is the direction of the
    # 5 mm step, known to stt |rot1|), within 1 in the local one
    srr, srt, str_, stt = 0.1, 0.2, 0.1, 0.2
    odo = (0.005, 0.0, 0.5)
    x, y, t = odo
    pr = motion.decompose(0, 0, 0, x, y, t)
    loc = motion.local_delta(0, 0, 0, x, y, t)
    q = (x, y + 0.02, t)
    lp_pr = motion.log_density(0, 0, 0, *q, tuple(pr), motion.noise(srr, srt, str_, stt, motion.PR))
    lp_loc = motion.log_density(0, 0, 0, *q, tuple(loc), motion.noise(srr, srt, str_, stt, motion.LOCAL))
    assert lp_pr < -0.5 * 30 ** 2
    assert lp_loc > -0.5


@pytest.mark.parametrize("model", [motion.PR, motion.LOCAL])
def test_sample_each_moves_every_pose_by_its_own_increment(model):
    rng = np.random.default_rng(5)
    n = 50
    poses = rng.normal(0, 1, (n, 3))
    noise = rng.standard_normal((n, 3))
    inc = np.stack([rng.normal(0, 0.3, n), rng.normal(0.3, 0.3, n), rng.normal(0, 0.3, n)], axis=1)
    got = motion.sample_each(poses, inc, noise, 0.1, 0.2, 0.1, 0.2, model, 0.03, 0.02)
    for k in range(n):     # the model's formulas written out, pose by pose
        (x, y, t), (a, b, c), (u, v, w) = poses[k], inc[k], noise[k]
        if model == motion.LOCAL:
            sx, sy, st = motion.local_sigmas(a, b, c, 0.1, 0.2, 0.1, 0.2, 0.03, 0.02)
            dx, dy = a + sx * u, b + sy * v
            want = (x + math.cos(t) * dx - math.sin(t) * dy, y + math.sin(t) * dx + math.cos(t) * dy,
                    motion.wrap(t + c + st * w))
        else:
            s1, st, s2 = motion.sigmas(a, b, c, 0.1, 0.2, 0.1, 0.2, 0.03, 0.02)
            want = motion.apply(x, y, t, a + s1 * u, b + st * v, c + s2 * w)
        np.testing.assert_allclose(got[k], want, rtol=0, atol=1e-12)
    # the floors widen the spread of a standing robot's samples to them
    z = rng.standard_normal((20000, 3))
    still = motion.sample_each(np.zeros((20000, 3)), np.zeros((20000, 3)), z, 0.1, 0.2, 0.1, 0.2, model, 0.03, 0.02)
    if model == motion.LOCAL:
        np.testing.assert_allclose(still.std(axis=0), [0.03, 0.03, 0.02], rtol=0.03)
    else:       # (rot1, trans, rot2): the translation along the first turn, the two turns add up
        np.testing.assert_allclose(still.std(axis=0)[[0, 2]], [0.03, 0.02 * math.sqrt(2)], rtol=0.03)
