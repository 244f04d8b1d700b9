"""Results on disk: maps (ROS map_server PGM + YAML, PNG, NPY) and trajectories, every file written
atomically (a temporary file in the same folder, then a rename)."""

from __future__ import annotations

import contextlib
import json
import os
import struct
import tempfile
import zlib

import numpy as np

from rbpf.errors import OutputError
from rbpf.occupancy import FREE_THRESH, OCCUPIED_THRESH


def ensure_dir(path) -> str:
    p = os.fspath(path)
    try:
        os.makedirs(p, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{p}: cannot create the output folder: {e.strerror}") from None
    if not os.access(p, os.W_OK):
        raise OutputError(f"{p}: the output folder is not writable")
    return p


@contextlib.contextmanager
def output_dir(path):
    """The output folder for the duration of a job: created if missing, and removed again if the job fails
    before it wrote anything there."""
    p = os.fspath(path)
    existed = os.path.isdir(p)
    ensure_dir(p)
    try:
        yield p
    except BaseException:
        if not existed:
            with contextlib.suppress(OSError):
                os.rmdir(p)          # only an empty folder goes
        raise


@contextlib.contextmanager
def atomic_open(path, mode="w"):
    """Open a temporary file beside ``path``; on success it replaces ``path`` in one rename."""
    d = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    except OSError as e:
        raise OutputError(f"{path}: cannot write: {e.strerror}") from None
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())      # mkstemp's 0600 would keep map_server (another user) out
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    """The process's umask (read by setting it and setting it back, the only portable way)."""
    m = os.umask(0o022)
    os.umask(m)
    return m


def write_text(path, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def write_json(path, obj) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_npy(path, arr) -> None:
    with atomic_open(path, "wb") as f:
        np.save(f, arr)


# ---- maps ------------------------------------------------------------------------------------------


def map_image(prob: np.ndarray) -> np.ndarray:
    """8-bit image of an occupancy map (row 0 = lowest y in, row 0 = top of the image out).

    map_server convention (negate 0): pixel value v means occupancy (255 - v) / 255; unknown (NaN) = 205.
    """
    img = np.full(prob.shape, 205, dtype=np.uint8)
    known = np.isfinite(prob)
    img[known] = np.clip(np.rint(255.0 * (1.0 - prob[known])), 0, 254).astype(np.uint8)
    return img[::-1].copy()


CROP_MARGIN = 10   # cells kept round the cells with evidence


def crop_to_evidence(prob, origin_xy, resolution):
    """``prob`` cut to the cells the map calls occupied or free (the trinary image's black and white: the faint
    evidence that early rays leave past walls not yet seen, and the cells no-return rays crossed without
    changing them, stay unknown) and ``CROP_MARGIN`` cells round them; the origin moved with it."""
    with np.errstate(invalid="ignore"):
        ev = (prob > OCCUPIED_THRESH) | (prob < FREE_THRESH)
    rows, cols = np.nonzero(ev.any(axis=1))[0], np.nonzero(ev.any(axis=0))[0]
    if rows.size == 0:
        return prob, origin_xy
    r0, r1 = max(rows[0] - CROP_MARGIN, 0), min(rows[-1] + 1 + CROP_MARGIN, prob.shape[0])
    c0, c1 = max(cols[0] - CROP_MARGIN, 0), min(cols[-1] + 1 + CROP_MARGIN, prob.shape[1])
    return prob[r0:r1, c0:c1], (origin_xy[0] + c0 * resolution, origin_xy[1] + r0 * resolution)


def trinary_image(prob: np.ndarray) -> np.ndarray:
    """The map files' image (row 0 = lowest y in, top row first out), map_server's trinary convention:
    occupied (p > OCCUPIED_THRESH) 0, free (p < FREE_THRESH) 254, and 205 wherever the evidence says neither:
    never observed, at the prior (a no-return ray that crossed a cell without changing it), or in between."""
    img = np.full(prob.shape, 205, dtype=np.uint8)
    with np.errstate(invalid="ignore"):
        img[prob > OCCUPIED_THRESH] = 0
        img[prob < FREE_THRESH] = 254
    return img[::-1].copy()


def _png_bytes(img: np.ndarray, level: int = 6) -> bytes:
    """A PNG (8-bit grey, or RGB when img has 3 channels) made with zlib alone."""
    h, w = img.shape[:2]
    colour = 2 if img.ndim == 3 else 0
    # the rows (each behind its filter byte 0) compressed in bands: no uncompressed copy of the whole image
    z = zlib.compressobj(level)
    parts = []
    for r in range(0, h, 256):
        band = np.ascontiguousarray(img[r:r + 256]).reshape(min(256, h - r), -1)
        parts.append(z.compress(np.concatenate([np.zeros((band.shape[0], 1), np.uint8), band], axis=1).tobytes()))
    parts.append(z.flush())
    data = b"".join(parts)

    def chunk(tag, body):
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0))
            + chunk(b"IDAT", data) + chunk(b"IEND", b""))


def write_png(path, img: np.ndarray) -> None:
    img = np.ascontiguousarray(img, dtype=np.uint8)
    with atomic_open(path, "wb") as f:
        f.write(_png_bytes(img))


def write_map(out_dir, prob: np.ndarray, origin_xy, resolution: float, name: str = "map") -> dict:
    """Write ``name``.pgm/.yaml/.png/.npy. ``prob``: occupancy probabilities (NaN = never observed), row 0 =
    lowest y; ``origin_xy``: world coordinates of the lower-left corner of cell [0, 0]. The images are
    trinary (:func:`trinary_image`); ``name``.npy keeps the probabilities. All are cut to the cells with
    evidence and a margin (:func:`crop_to_evidence`), the origin with them."""
    prob, origin_xy = crop_to_evidence(prob, origin_xy, resolution)
    img = trinary_image(prob)
    h, w = img.shape
    pgm = os.path.join(out_dir, f"{name}.pgm")
    with atomic_open(pgm, "wb") as f:
        f.write(b"P5\n# rbpf occupancy map\n%d %d\n255\n" % (w, h))
        f.write(img.tobytes())
    write_png(os.path.join(out_dir, f"{name}.png"), img)
    write_npy(os.path.join(out_dir, f"{name}.npy"), np.asarray(prob, dtype=np.float32))   # no copy of a float32 map
    yaml = (f"image: {name}.pgm\nresolution: {resolution:.6f}\n"
            f"origin: [{origin_xy[0]:.6f}, {origin_xy[1]:.6f}, 0.000000]\n"
            f"mode: trinary\nnegate: 0\noccupied_thresh: {OCCUPIED_THRESH}\nfree_thresh: {FREE_THRESH}\n"
            f"# {name}.npy: float32 occupancy probabilities, NaN = never observed, row 0 = lowest y,\n"
            f"# cell [r, c] centred at origin + ((c + 0.5) * resolution, (r + 0.5) * resolution)\n"
            f"npy: {name}.npy\nwidth: {w}\nheight: {h}\n")
    write_text(os.path.join(out_dir, f"{name}.yaml"), yaml)
    return {"width": w, "height": h, "resolution": resolution, "origin": [float(origin_xy[0]), float(origin_xy[1])]}


def read_map(yaml_path):
    """(prob, origin_xy, resolution) of a map written by :func:`write_map`."""
    meta = {}
    with open(yaml_path) as f:
        for line in f:
            if ":" in line and not line.startswith("#"):
                k, v = line.split(":", 1)
                meta[k.strip()] = v.strip()
    prob = np.load(os.path.join(os.path.dirname(yaml_path), meta["npy"]))
    origin = [float(v) for v in meta["origin"].strip("[]").split(",")[:2]]
    return prob, origin, float(meta["resolution"])


# ---- trajectories ------------------------------------------------------------------------------------
def write_trajectory(out_dir, stamps_str, poses, name: str = "trajectory") -> None:
    """``name``.txt (``t x y theta``, t exactly as printed in the log) and ``name``.tum
    (``t x y z qx qy qz qw``, for evo)."""
    poses = np.asarray(poses, dtype=np.float64)
    with atomic_open(os.path.join(out_dir, f"{name}.txt")) as f:
        for t, p in zip(stamps_str, poses):
            f.write(f"{t} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n")
    with atomic_open(os.path.join(out_dir, f"{name}.tum")) as f:
        for t, p in zip(stamps_str, poses):
            f.write(f"{t} {p[0]:.6f} {p[1]:.6f} 0.000000 0.000000 0.000000 "
                    f"{np.sin(p[2] / 2):.9f} {np.cos(p[2] / 2):.9f}\n")


def text_rows(path, min_fields: int, form: str):
    """(line number, tokens) of each non-empty, non-comment line of a whitespace-separated text file;
    InputError naming file:line when a line has fewer than ``min_fields`` fields (``form`` shows the form)."""
    from rbpf.errors import InputError

    try:
        f = open(path)
    except OSError as e:
        raise InputError(f"{path}: cannot open: {e.strerror}") from None
    with f:
        for n, line in enumerate(f, 1):
            tok = line.split()
            if not tok or tok[0].startswith("#"):
                continue
            if len(tok) < min_fields:
                raise InputError(f"{path}:{n}: expected '{form}', found {len(tok)} fields")
            yield n, tok


def read_trajectory(path):
    """(stamp strings, (N, 3) poses) of a ``t x y theta`` file; raises InputError naming file:line."""
    from rbpf.errors import InputError

    stamps, poses = [], []
    for n, tok in text_rows(path, 4, "t x y theta"):
        try:
            p = [float(tok[1]), float(tok[2]), float(tok[3])]
            float(tok[0])
        except ValueError:
            raise InputError(f"{path}:{n}: a field is not a number") from None
        stamps.append(tok[0])
        poses.append(p)
    if not poses:
        raise InputError(f"{path}: no poses")
    return stamps, np.array(poses)
