"""Copy-on-write tiled occupancy grids: one pool of tiles shared by many maps (one per particle).

Layout: see :mod:`scanmatch.tiles`. Each map is a row of ``tables`` (``(N, TY, TX)`` tile ids, -1 = never
observed). Tiles carry reference counts; ``fork`` shares every tile of the chosen maps in O(tiles);
``make_writable`` gives a map private copies of the tiles a scan is about to touch (the first write to a
shared tile copies it, a tile never observed is allocated); a tile whose count falls to zero goes back to
the free list and is reused. Tables grow in every direction as scans reach new ground, so no map bounds are
configured.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rbpf.pages import page_release
from rbpf.raycast import ray_cells
from scanmatch.tiles import HITS, MX, MY, NCH, STATE, VISITS, empty_log_odds, empty_pool, state_of, tile_of

LO = -1   # GridSet.window's channel for the log-odds (kept beside the pool, not in it)

__all__ = ["GridSet", "LO", "HITS", "VISITS", "MX", "MY", "STATE", "NCH"]


@njit(cache=True)
def _share(tables, ref):
    for k in range(tables.shape[0]):
        for ty in range(tables.shape[1]):
            for tx in range(tables.shape[2]):
                t = tables[k, ty, tx]
                if t >= 0:
                    ref[t] += 1


@njit(cache=True)
def _release(tables, ref, free_stack, free_top):
    for k in range(tables.shape[0]):
        for ty in range(tables.shape[1]):
            for tx in range(tables.shape[2]):
                t = tables[k, ty, tx]
                if t >= 0:
                    ref[t] -= 1
                    if ref[t] == 0:
                        free_stack[free_top[0]] = t
                        free_top[0] += 1


@njit(cache=True, inline="always")
def _copy_row(tables, ref, free_stack, free_top, s, k):
    """Map k := map s, entry by entry where they differ: the tile map k held there released (to the free list
    when no map holds it any more), map s's shared."""
    for ty in range(tables.shape[1]):
        for tx in range(tables.shape[2]):
            a = tables[k, ty, tx]
            b = tables[s, ty, tx]
            if a == b:
                continue
            if b >= 0:
                ref[b] += 1
            if a >= 0:
                ref[a] -= 1
                if ref[a] == 0:
                    free_stack[free_top[0]] = a
                    free_top[0] += 1
            tables[k, ty, tx] = b


@njit(cache=True)
def _fork_sorted(tables, ref, free_stack, free_top, parents):
    """Map k := map parents[k] for every k, in place, for parents in increasing order (systematic resampling's):
    first the maps whose parent comes after them, in increasing order, then those whose parent comes before
    them, in decreasing order. With sorted parents, each map is read by all its copies before it is written."""
    n = tables.shape[0]
    for k in range(n):
        if parents[k] > k:
            _copy_row(tables, ref, free_stack, free_top, parents[k], k)
    for k in range(n - 1, -1, -1):
        if parents[k] < k:
            _copy_row(tables, ref, free_stack, free_top, parents[k], k)


@njit(cache=True)
def _adopt(tables, ref, free_stack, free_top, of):
    """Map k := map of[k] (of[of[k]] = of[k]: the sources are not written)."""
    for k in range(tables.shape[0]):
        if of[k] != k:
            _copy_row(tables, ref, free_stack, free_top, of[k], k)


@njit(cache=True, parallel=True)
def _foreign_tiles(ref, tables, which, tox, toy, rays, inv_tile, out_x, out_y, counts):
    """The tiles along the rays of each map ``which[q]`` (``rays`` = (starts_x, starts_y, ends_x, ends_y): from
    starts_x/starts_y[q, b] to ends_x/ends_y[q, b], NaN = no ray) that are not its own yet (never observed, or
    shared), in ray order, a tile met again at once listed once: table indices into out_x/out_y[q, :counts[q]];
    counts[q] = -1 when the row is too short. The maps in parallel: nothing is written but the lists."""
    starts_x, starts_y, ends_x, ends_y = rays
    ntx = tables.shape[2]
    nty = tables.shape[1]
    cap = out_x.shape[1]
    for q in prange(which.shape[0]):
        k = which[q]
        buf_i = np.empty(8192, dtype=np.int64)  # a ray crosses fewer tiles than this (4096 tiles = 6.5 km)
        buf_j = np.empty(8192, dtype=np.int64)
        c = 0
        px = -1
        py = -1
        for b in range(ends_x.shape[1]):
            if c < 0:
                break
            ex = ends_x[q, b]
            if ex != ex:
                continue
            n = ray_cells(starts_x[q, b] * inv_tile, starts_y[q, b] * inv_tile, ex * inv_tile, ends_y[q, b] * inv_tile,
                          buf_i, buf_j)
            for r in range(n):
                tx = buf_i[r] - tox
                ty = buf_j[r] - toy
                if tx < 0 or ty < 0 or tx >= ntx or ty >= nty:
                    continue
                t = tables[k, ty, tx]
                if (t >= 0 and ref[t] == 1) or (tx == px and ty == py):
                    continue
                if c == cap:
                    c = -1
                    break
                out_x[q, c] = tx
                out_y[q, c] = ty
                c += 1
                px = tx
                py = ty
        counts[q] = c


@njit(cache=True)
def _make_writable(ref, free_stack, free_top, tables, which, out_x, out_y, counts, seen, epoch, dst, src):
    """Give each map ``which[q]`` private tiles for those :func:`_foreign_tiles` listed for it, in order (a tile
    shared with a map done before may have become its own since): a free tile each, to be filled
    (:func:`_fill_tiles`) from the shared one, ``src``, or as never observed, -1. Returns (0 or 1 when the
    pool ran out of free tiles: list again and call again after growing it, the work done so far stays done,
    epoch, tiles handed out into dst/src)."""
    nd = 0
    for q in range(which.shape[0]):
        k = which[q]
        epoch += 1
        for c in range(counts[q]):
            tx = out_x[q, c]
            ty = out_y[q, c]
            if seen[ty, tx] == epoch:
                continue
            t = tables[k, ty, tx]
            if t >= 0 and ref[t] == 1:
                seen[ty, tx] = epoch
                continue
            if free_top[0] == 0:
                return 1, epoch, nd
            free_top[0] -= 1
            new = free_stack[free_top[0]]
            dst[nd] = new
            src[nd] = t
            nd += 1
            if t >= 0:
                ref[t] -= 1   # still >= 1: a source is not freed before it is copied
            ref[new] = 1
            tables[k, ty, tx] = new
            seen[ty, tx] = epoch
    return 0, epoch, nd


@njit(cache=True, parallel=True)
def _fill_tiles(pool, lo, dst, src, nd, prior):
    """Tile dst[d] := a copy of tile src[d], or never observed where src[d] = -1 (the tiles in parallel: the
    destinations were free, so none is a source). Each tile is copied as flat runs of elements: assigning
    whole 3-D tiles goes through numba's n-dimensional iterator, several times slower."""
    has_lo = lo.shape[0] > 0
    cap = pool.shape[0]
    ncell = pool.shape[1] * pool.shape[2]
    fp = pool.reshape(cap, ncell * pool.shape[3])
    fl = lo.reshape(lo.shape[0], ncell)
    for d in prange(nd):
        new = dst[d]
        t = src[d]
        a = fp[new]
        if t < 0:
            a[:] = 0
            if has_lo:
                fl[new][:] = prior
        else:
            b = fp[t]
            for e in range(a.shape[0]):
                a[e] = b[e]
            if has_lo:
                a3 = fl[new]
                b3 = fl[t]
                for e in range(a3.shape[0]):
                    a3[e] = b3[e]


class GridSet:
    """N occupancy grids sharing one tile pool.

    resolution   cell size in metres
    tile_shift   log2 of the tile side in cells (5 -> 32 x 32 cells)
    prior        log-odds of a cell never observed (l_0)
    log_odds     whether the cells keep log-odds (``lo``, float32 beside the pool); without them, 5 bytes a cell
                 instead of 9: the counting model, mean hit points and states, all the scan matcher reads
    occ_thr      the hits / visits above which a cell is occupied for the scan matcher: ``state`` (the pool's
                 STATE bytes as an (M, T, T) view) holds each cell's :func:`scanmatch.tiles.occupancy_state`
    """

    def __init__(self, n_maps: int, resolution: float, tile_shift: int = 5, capacity: int = 256,
                 prior: float = 0.0, log_odds: bool = True, occ_thr: float = 0.1):
        self.prior = float(prior)
        if not (0.0 < occ_thr < 1.0):   # > 0: a visit never raises a cell's state (the mapper relies on it)
            raise ValueError(f"occ_thr must be in (0, 1), got {occ_thr!r}")
        self.occ_thr = float(occ_thr)
        if resolution <= 0 or not math.isfinite(resolution):
            raise ValueError(f"resolution must be a positive number of metres, got {resolution!r}")
        self.resolution = float(resolution)
        self.tile_shift = int(tile_shift)
        self.tile_size = 1 << self.tile_shift
        self.tox = 0
        self.toy = 0
        self._epoch = 0
        self.peak_in_use = 0   # the most tiles in use at once (checked after each make_writable)
        self._log_odds = bool(log_odds)
        self._empty(n_maps, capacity, log_odds)

    def _empty(self, n_maps: int, capacity: int, log_odds: bool) -> None:
        """No map, and a pool of ``capacity`` free tiles."""
        self.pool = empty_pool(capacity, self.tile_shift)
        self.lo = empty_log_odds(capacity, self.tile_shift, log_odds)
        self.ref = np.zeros(capacity, dtype=np.int32)
        self.free_stack = np.arange(capacity - 1, -1, -1, dtype=np.int32)
        self.free_top = np.array([capacity], dtype=np.int64)
        self.tables = np.full((n_maps, 1, 1), -1, dtype=np.int32)
        self._seen = np.zeros((1, 1), dtype=np.int64)
        self._lists = (np.empty((0, 1024), dtype=np.int32),) * 2   # make_writable's tile lists, kept

    # ---- sizes -------------------------------------------------------------------------------------
    @property
    def n_maps(self) -> int:
        return self.tables.shape[0]

    @property
    def log_odds(self) -> bool:
        """Whether the cells keep log-odds (else only the counting model)."""
        return self._log_odds

    @property
    def state(self) -> np.ndarray:
        """The cells' occupancy states for the scan matcher, ``(M, T, T)`` uint8: a view of the pool's STATE bytes."""
        return state_of(self.pool)

    def view(self, k: int | None = None):
        """The maps as the scan matcher's kernels read them (:data:`scanmatch.tiles.Grid`): map ``k``, or all of
        them (the table a stack of the maps' tables)."""
        from scanmatch.tiles import Grid

        table = self.tables if k is None else self.tables[k]
        return Grid(self.pool, self.state, table, int(self.tox), int(self.toy), int(self.tile_shift),
                    float(self.resolution))

    @property
    def capacity(self) -> int:
        return self.pool.shape[0]

    @property
    def tiles_in_use(self) -> int:
        return int(self.capacity - self.free_top[0])

    @property
    def tile_bytes(self) -> int:
        return self.tile_size * self.tile_size * (self.pool.shape[3] * self.pool.itemsize
                                                  + (4 if self.log_odds else 0))

    def nbytes_in_use(self) -> int:
        return self.tiles_in_use * self.tile_bytes + self.tables.nbytes

    # ---- growth ------------------------------------------------------------------------------------
    def _grow_pool(self, at_least: int) -> None:
        old = self.capacity
        new = max(int(old * 1.5) + 16, old + at_least)
        pool = np.empty((new,) + self.pool.shape[1:], dtype=self.pool.dtype)   # tiles are set when allocated
        _move_rows(self.pool, pool)
        self.pool = pool
        if self.log_odds:
            lo = np.empty((new,) + self.lo.shape[1:], dtype=np.float32)
            _move_rows(self.lo, lo)
            self.lo = lo
        ref = np.zeros(new, dtype=np.int32)
        ref[:old] = self.ref
        self.ref = ref
        stack = np.empty(new, dtype=np.int32)
        top = int(self.free_top[0])
        stack[:top] = self.free_stack[:top]
        added = np.arange(new - 1, old - 1, -1, dtype=np.int32)
        stack[top:top + added.size] = added
        self.free_stack = stack
        self.free_top[0] = top + added.size

    def ensure_bounds(self, xmin: float, ymin: float, xmax: float, ymax: float) -> None:
        """Grow the tables so that the world box is covered (with a margin, so growth is rare)."""
        tw = self.tile_size * self.resolution
        t0x, t0y = int(math.floor(xmin / tw)), int(math.floor(ymin / tw))
        t1x, t1y = int(math.floor(xmax / tw)), int(math.floor(ymax / tw))
        n, ty, tx = self.tables.shape
        if t0x >= self.tox and t0y >= self.toy and t1x < self.tox + tx and t1y < self.toy + ty and tx > 1:
            return
        m = 4
        if tx == 1 and ty == 1 and np.all(self.tables < 0):
            nx0, ny0, nx1, ny1 = t0x - m, t0y - m, t1x + m, t1y + m
        else:
            nx0 = min(self.tox, t0x - m) if t0x < self.tox else self.tox
            ny0 = min(self.toy, t0y - m) if t0y < self.toy else self.toy
            nx1 = max(self.tox + tx - 1, t1x + m) if t1x >= self.tox + tx else self.tox + tx - 1
            ny1 = max(self.toy + ty - 1, t1y + m) if t1y >= self.toy + ty else self.toy + ty - 1
        new = np.full((n, ny1 - ny0 + 1, nx1 - nx0 + 1), -1, dtype=np.int32)
        ox, oy = self.tox - nx0, self.toy - ny0
        new[:, oy:oy + ty, ox:ox + tx] = self.tables
        self.tables = new
        self.tox, self.toy = nx0, ny0
        self._seen = np.zeros(new.shape[1:], dtype=np.int64)

    def put_tiles(self, k: int, at: np.ndarray, tiles: np.ndarray) -> None:
        """Map ``k``'s tiles at table entries ``at`` ((M, 2) rows ty, tx, never observed so far) become new
        tiles holding ``tiles`` ((M, T, T, NCH) cells): a map read from a file."""
        at = np.asarray(at, dtype=np.int64).reshape(-1, 2)
        m = at.shape[0]
        if m == 0:
            return
        if (self.tables[k, at[:, 0], at[:, 1]] >= 0).any():
            raise ValueError("put_tiles: a table entry already holds a tile")
        if m > int(self.free_top[0]):
            self._grow_pool(m - int(self.free_top[0]))
        top = int(self.free_top[0])
        ids = self.free_stack[top - m:top][::-1].copy()     # popped as allocation pops them, top first
        self.free_top[0] = top - m
        self.pool[ids] = tiles
        self.ref[ids] = 1
        self.tables[k, at[:, 0], at[:, 1]] = ids

    # ---- copy on write -------------------------------------------------------------------------------
    def fork(self, parents) -> None:
        """Replace the maps by copies of maps ``parents`` (resampling): every tile shared, none copied."""
        parents = np.ascontiguousarray(parents, dtype=np.int64)
        if parents.shape == (self.n_maps,) and parents.size and parents.min() >= 0 and parents.max() < self.n_maps \
                and (parents[1:] >= parents[:-1]).all():
            # resampling's case: in place, without a second set of tables (with many particles and small
            # tiles the tables are megabytes)
            _fork_sorted(self.tables, self.ref, self.free_stack, self.free_top, parents)
            return
        new = self.tables[parents]
        _share(new, self.ref)
        _release(self.tables, self.ref, self.free_stack, self.free_top)
        self.tables = new

    def adopt(self, of) -> None:
        """Map k becomes a copy of map ``of[k]`` (a map that is its own source, ``of[of[k]] == of[k]``), sharing
        its tiles: after resampling, the copies of one parent take the map the parent's first copy has just
        updated, in O(tiles that differ)."""
        of = np.ascontiguousarray(of, dtype=np.int64)
        if of.shape != (self.n_maps,) or (of < 0).any() or (of >= self.n_maps).any() or (of[of] != of).any():
            raise ValueError("adopt: of[k] must be a map index whose own source is itself")
        _adopt(self.tables, self.ref, self.free_stack, self.free_top, of)

    def discard(self) -> None:
        """Drop every map and the pool with them, handing its memory back (the particles' maps once the run is
        over and the final map is built on its own); sizes and ``peak_in_use`` stay readable."""
        self._empty(self.n_maps, 0, self.log_odds)

    def make_writable(self, which, starts_x, starts_y, ends_x, ends_y) -> None:
        """Private tiles for maps ``which`` along the rays from starts_x/starts_y[q, b] to ends_x/ends_y[q, b] (NaN
        = no ray)."""
        which = np.ascontiguousarray(which, dtype=np.int64)
        inv_tile = 1.0 / (self.tile_size * self.resolution)
        n = which.shape[0]
        while True:
            # the tiles to copy or create are found for all maps in parallel, then handed out in order
            if self._lists[0].shape[0] < n:
                self._lists = tuple(np.empty((n, self._lists[0].shape[1]), dtype=np.int32) for _ in range(2))
            counts = np.empty(n, dtype=np.int64)
            _foreign_tiles(self.ref, self.tables, which, self.tox, self.toy, (starts_x, starts_y, ends_x, ends_y),
                           inv_tile, self._lists[0], self._lists[1], counts)
            if (counts < 0).any():
                self._lists = tuple(np.empty((n, 2 * self._lists[0].shape[1]), dtype=np.int32) for _ in range(2))
                continue
            m = int(counts.sum())
            dst = np.empty(m, dtype=np.int32)
            src = np.empty(m, dtype=np.int32)
            status, self._epoch, nd = _make_writable(self.ref, self.free_stack, self.free_top, self.tables, which,
                                                     self._lists[0], self._lists[1], counts, self._seen, self._epoch,
                                                     dst, src)
            _fill_tiles(self.pool, self.lo, dst, src, nd, self.prior)
            if status == 0:
                self.peak_in_use = max(self.peak_in_use, self.tiles_in_use)
                return
            self._grow_pool(ends_x.shape[0] * 16)

    # ---- export ------------------------------------------------------------------------------------
    def extent_cells(self, k: int):
        """(i0, j0, i1, j1) global cell bounds (inclusive-exclusive) of map k's observed tiles, or None."""
        ty, tx = np.nonzero(self.tables[k] >= 0)
        if ty.size == 0:
            return None
        t = self.tile_size
        return ((tx.min() + self.tox) * t, (ty.min() + self.toy) * t,
                (tx.max() + 1 + self.tox) * t, (ty.max() + 1 + self.toy) * t)

    def window(self, k: int, i0: int, j0: int, width: int, height: int, channel: int = LO,
               fill: float = 0.0) -> np.ndarray:
        """Dense float32 copy of one channel of map k (HITS, VISITS, MX, MY, STATE of the pool, or LO, the
        log-odds) for cells [i0, i0+width) x [j0, j0+height); row 0 = lowest y. Cells in tiles never observed get
        ``fill``."""
        out = np.full((height, width), fill, dtype=np.float32)
        if channel == LO:
            if not self.log_odds:
                raise ValueError("these maps keep no log-odds (GridSet(log_odds=False)); read the counting model")
            _copy_window(self.lo[..., None], self.tables[k], self.tox, self.toy, self.tile_shift, i0, j0, 0, out)
        else:
            _copy_window(self.pool, self.tables[k], self.tox, self.toy, self.tile_shift, i0, j0, channel, out)
        return out


def _move_rows(src: np.ndarray, dst: np.ndarray, chunk_bytes: int = 32 << 20) -> None:
    """dst[:len(src)] = src, handing src's memory back to the system chunk by chunk as it is copied (src is
    dropped afterwards), so that growing the pool costs one chunk of memory instead of the whole old pool."""
    n = src.shape[0]
    row = src[0].nbytes if n else 1
    step = max(1, chunk_bytes // row)
    release = page_release()
    for a in range(0, n, step):
        b = min(n, a + step)
        dst[a:b] = src[a:b]
        if release is not None:
            release(src[a:b])


@njit(cache=True)
def _copy_window(pool, table, tox, toy, tshift, i0, j0, channel, out):
    m = (1 << tshift) - 1
    h, w = out.shape
    for r in range(h):
        j = j0 + r
        for c in range(w):
            i = i0 + c
            t = tile_of(table, tox, toy, tshift, i, j)
            if t >= 0:
                out[r, c] = pool[t, j & m, i & m, channel]
