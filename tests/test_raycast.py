import numpy as np
import pytest

from rbpf.raycast import max_cells, ray_cells
from reference import ray_cells_ref


def _trace(u0, v0, u1, v1):
    n = max_cells(np.hypot(u1 - u0, v1 - v0))
    bi = np.empty(n, dtype=np.int64)
    bj = np.empty(n, dtype=np.int64)
    k = ray_cells(u0, v0, u1, v1, bi, bj)
    return list(zip(bi[:k].tolist(), bj[:k].tolist()))


@pytest.mark.parametrize("seed", range(5))
def test_ray_cells_match_reference(seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        u0, v0 = rng.uniform(-30, 30, 2)
        ang = rng.uniform(-np.pi, np.pi)
        L = rng.uniform(0, 25)
        u1, v1 = u0 + L * np.cos(ang), v0 + L * np.sin(ang)
        assert _trace(u0, v0, u1, v1) == ray_cells_ref(u0, v0, u1, v1)


def test_axis_aligned_and_degenerate_rays():
    assert _trace(0.5, 0.5, 3.5, 0.5) == [(0, 0), (1, 0), (2, 0), (3, 0)]
    assert _trace(0.5, 0.5, 0.5, -2.5) == [(0, 0), (0, -1), (0, -2), (0, -3)]
    assert _trace(-0.2, 1.3, -0.7, 1.9) == [(-1, 1)]


def test_cell_count_is_manhattan_distance_plus_one():
    rng = np.random.default_rng(9)
    for _ in range(500):
        u0, v0, u1, v1 = rng.uniform(-50, 50, 4)
        cells = _trace(u0, v0, u1, v1)
        assert len(cells) == abs(int(np.floor(u1)) - int(np.floor(u0))) + abs(int(np.floor(v1)) - int(np.floor(v0))) + 1
        assert cells[0] == (int(np.floor(u0)), int(np.floor(v0)))
        assert cells[-1] == (int(np.floor(u1)), int(np.floor(v1)))
        steps = np.abs(np.diff(np.array(cells), axis=0)).sum(axis=1)
        assert np.all(steps == 1)
