"""Maps from files: a ROS map_server map (YAML + PGM, rbpf's own or another tool's) read as occupancy
probabilities, and made into the scan matcher's grid for localization on a fixed map.

map_server's convention: a pixel value v (0-255) means occupancy p = (255 - v) / 255 (``negate: 0``; with
``negate: 1``, p = v / 255); ``mode: trinary`` (the default) makes a cell occupied where p > occupied_thresh,
free where p < free_thresh and unknown between; ``mode: scale`` keeps p between the thresholds and is
unknown only at 205 exactly. The image's top row is the highest y; ``origin`` is the world pose of its
lower-left pixel (a rotated origin is refused: map_server ignores it too).
"""

from __future__ import annotations

import os

import numpy as np

from rbpf.errors import InputError


def _yaml_fields(path: str) -> dict:
    """The ``key: value`` lines of a map_server YAML file (flat, as map_server writes and reads them)."""
    try:
        f = open(path)
    except OSError as e:
        raise InputError(f"{path}: cannot open: {e.strerror}") from None
    meta = {}
    with f:
        for n, line in enumerate(f, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            if ":" not in text:
                raise InputError(f"{path}:{n}: not a 'key: value' line: {line.strip()!r}")
            k, v = text.split(":", 1)
            meta[k.strip()] = (v.strip().strip("'\""), n)
    return meta


def _number(meta, key, path, default=None) -> float:
    if key not in meta:
        if default is None:
            raise InputError(f"{path}: no '{key}' field (a map_server map.yaml has image, resolution and origin)")
        return float(default)
    v, n = meta[key]
    try:
        return float(v)
    except ValueError:
        raise InputError(f"{path}:{n}: field '{key}': not a number: {v!r}") from None


def read_pgm(path: str) -> np.ndarray:
    """The pixels of a binary (P5) or text (P2) PGM image, top row first, as uint8 (16-bit images scaled)."""
    try:
        data = open(path, "rb").read()
    except OSError as e:
        raise InputError(f"{path}: cannot open the map image: {e.strerror}") from None
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise InputError(f"{path}: not a PGM image (starts with {magic!r}, not P5 or P2)")
    fields, pos = [], 2
    while len(fields) < 3:            # width, height, maxval; comments start with '#'
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.find(b"\n", pos) + 1 or len(data)
            continue
        end = pos
        while end < len(data) and not data[end:end + 1].isspace():
            end += 1
        if end == pos:
            raise InputError(f"{path}: PGM header cut short")
        fields.append(data[pos:end])
        pos = end
    try:
        w, h, maxval = (int(x) for x in fields)
    except ValueError:
        raise InputError(f"{path}: PGM header is not three numbers: {fields!r}") from None
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise InputError(f"{path}: PGM header out of range: {w} x {h}, maxval {maxval}")
    if magic == b"P5":
        pos += 1                      # one whitespace byte after maxval
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        need = w * h * dtype.itemsize
        if len(data) - pos < need:
            raise InputError(f"{path}: PGM has {len(data) - pos} bytes of pixels, {need} expected")
        px = np.frombuffer(data, dtype=dtype, count=w * h, offset=pos).reshape(h, w)
    else:
        try:
            px = np.array(data[pos:].split()[:w * h], dtype=np.int64)
        except ValueError:
            raise InputError(f"{path}: PGM pixels are not numbers") from None
        if px.size != w * h:
            raise InputError(f"{path}: PGM has {px.size} pixels, {w * h} expected")
        px = px.reshape(h, w)
    if maxval != 255:
        px = np.rint(px.astype(np.float64) * (255.0 / maxval))
    return px.astype(np.uint8)


def read_map_file(yaml_path) -> tuple[np.ndarray, tuple[float, float], float]:
    """(prob, origin_xy, resolution) of a map_server map: prob float32 (row 0 = lowest y), NaN where the map
    says unknown; free cells 0, occupied cells 1 in trinary mode."""
    path = os.fspath(yaml_path)
    meta = _yaml_fields(path)
    if "image" not in meta:
        raise InputError(f"{path}: no 'image' field (a map_server map.yaml names its PGM image)")
    res = _number(meta, "resolution", path)
    if not res > 0:
        raise InputError(f"{path}:{meta['resolution'][1]}: field 'resolution': must be > 0 m, got {res}")
    ov, on = meta.get("origin", ("", 0))
    try:
        origin = [float(v) for v in ov.strip("[]").split(",")]
    except ValueError:
        origin = []
    if len(origin) != 3:
        raise InputError(f"{path}:{on}: field 'origin': expected [x, y, yaw], got {ov!r}")
    if abs(origin[2]) > 1e-9:
        raise InputError(f"{path}:{on}: field 'origin': a rotated map (yaw {origin[2]}) is not supported")
    negate = int(_number(meta, "negate", path, 0))
    occ_t = _number(meta, "occupied_thresh", path, 0.65)
    free_t = _number(meta, "free_thresh", path, 0.196)
    mode = meta.get("mode", ("trinary", 0))[0]
    if mode not in ("trinary", "scale"):
        raise InputError(f"{path}:{meta['mode'][1]}: field 'mode': {mode!r} is not read (trinary or scale)")
    image = meta["image"][0]
    image = image if os.path.isabs(image) else os.path.join(os.path.dirname(os.path.abspath(path)), image)
    px = read_pgm(image)[::-1].astype(np.float32)          # row 0 = lowest y
    p = px / 255.0 if negate else (255.0 - px) / 255.0
    prob = np.full(px.shape, np.nan, dtype=np.float32)
    if mode == "trinary":
        prob[p > occ_t] = 1.0
        prob[p < free_t] = 0.0
    else:
        known = px != 205
        prob[known] = p[known]
    return prob, (origin[0], origin[1]), res


def grid_from_map(prob, origin_xy, resolution: float, occ_thr: float, tile_shift: int = 5):
    """A :class:`rbpf.grid.GridSet` of one map holding ``prob`` for the scan matcher: a cell above
    OCCUPIED_THRESH is a hit (one visit, one hit: occupied for any threshold under 1), one below FREE_THRESH
    a visit without a hit, the rest never visited; each occupied cell's mean hit point is the map cell's
    centre, so a map whose origin is off rbpf's cell lattice keeps its walls where the image has them."""
    from rbpf.grid import GridSet
    from rbpf.occupancy import FREE_THRESH, OCCUPIED_THRESH
    from scanmatch.tiles import HITS, MX, MY, QSCALE, STATE, VISITS

    prob = np.asarray(prob, dtype=np.float32)
    h, w = prob.shape
    g = GridSet(1, resolution, tile_shift, capacity=16, log_odds=False, occ_thr=occ_thr)
    with np.errstate(invalid="ignore"):
        occ = prob > OCCUPIED_THRESH
        free = prob < FREE_THRESH
    if not (occ.any() or free.any()):
        raise InputError("the map has no occupied or free cell")
    # each map cell's centre, and the rbpf cell holding it
    cx = origin_xy[0] + (np.arange(w) + 0.5) * resolution
    cy = origin_xy[1] + (np.arange(h) + 0.5) * resolution
    gi = np.floor(cx / resolution).astype(np.int64)
    gj = np.floor(cy / resolution).astype(np.int64)
    fx = np.clip(np.rint((cx / resolution - gi) * QSCALE), 0, QSCALE).astype(np.uint8)
    fy = np.clip(np.rint((cy / resolution - gj) * QSCALE), 0, QSCALE).astype(np.uint8)
    g.ensure_bounds(gi[0] * resolution, gj[0] * resolution, (gi[-1] + 1) * resolution, (gj[-1] + 1) * resolution)
    t = g.tile_size
    i0, j0 = g.tox * t, g.toy * t
    ty_n, tx_n = g.tables.shape[1:]
    cells = np.zeros((ty_n * t, tx_n * t, 5), dtype=np.uint8)      # [j - j0, i - i0, channel]
    jj, ii = gj[:, None] - j0, gi[None, :] - i0
    jj, ii = np.broadcast_to(jj, (h, w)), np.broadcast_to(ii, (h, w))
    known = occ | free
    cells[jj[known], ii[known], VISITS] = 1
    cells[jj[occ], ii[occ], HITS] = 1
    cells[jj[occ], ii[occ], STATE] = 2
    cells[jj[occ], ii[occ], MX] = np.broadcast_to(fx[None, :], (h, w))[occ]
    cells[jj[occ], ii[occ], MY] = np.broadcast_to(fy[:, None], (h, w))[occ]
    tiles = cells.reshape(ty_n, t, tx_n, t, 5).transpose(0, 2, 1, 3, 4)
    used = np.argwhere(tiles[..., VISITS].any(axis=(2, 3)))
    g.put_tiles(0, used, tiles[used[:, 0], used[:, 1]])
    return g
