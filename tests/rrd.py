"""Reading a saved Rerun recording back for the tests (rerun-sdk 0.41: ``rerun.chunk.RrdReader``)."""

from __future__ import annotations

import struct
import zlib

import numpy as np


def read_rrd(path):
    """{entity path: list of rows}, each row a dict: the index values ('scan', 'time' in ns; absent for
    static rows) and every component column 'Archetype:field' as Python values. Rows in time order."""
    import rerun.chunk as rc

    out = {}
    for ch in rc.RrdReader(str(path)).stream():
        rb = ch.to_record_batch()
        cols = {n: rb.column(i).to_pylist() for i, n in enumerate(rb.schema.names)
                if n != "rerun.controls.RowId"}
        rows = out.setdefault(ch.entity_path, [])
        for r in range(rb.num_rows):
            row = {n: v[r] for n, v in cols.items() if v[r] is not None}
            row["static"] = ch.is_static
            rows.append(row)
    for rows in out.values():
        rows.sort(key=lambda r: (not r["static"], r.get("scan", -1)))
    return out


def timelines(path):
    import rerun.chunk as rc

    names = set()
    for ch in rc.RrdReader(str(path)).stream():
        names |= set(ch.timeline_names)
    return names


def decode_png(data: bytes) -> np.ndarray:
    """8-bit grey or RGB PNG without interlace and with filter 0 on every row (as rbpf writes them)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n, = struct.unpack(">I", data[pos:pos + 4])
        tag = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + n]
        if tag == b"IHDR":
            w, h, depth, colour = struct.unpack(">IIBB", body[:10])
            ch = 3 if colour == 2 else 1
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + w * ch)
    assert (raw[:, 0] == 0).all()
    img = raw[:, 1:]
    return img.reshape(h, w, ch) if ch == 3 else img.reshape(h, w)
