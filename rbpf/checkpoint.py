"""Checkpoints of a run: the filter state (particles, weights, paths, copy-on-write grids, generator state)
and the scan to go on from, in one .npz written atomically. Resuming re-reads the log and replays the gate
and odometry checks up to that scan (they are deterministic), so only the filter's state is stored."""

from __future__ import annotations

import json
import os

import numpy as np

from rbpf.errors import InputError
from rbpf.outputs import atomic_open

NAME = "checkpoint.npz"
VERSION = 6   # 2: cells ordered hits, visits, sx, sy, log-odds; particle maps without log-odds; 3: cell states;
              # 4: uint16 cells (hits, visits, mean hit offsets), log-odds beside them;
              # 5: the mean hit offsets one byte each, in one uint16 channel;
              # 6: uint8 cells (hits, visits, mean hit offsets x and y, state)


def save(out_dir, pf, next_scan: int, history: dict, cfg_toml: str, log: str) -> str:
    g, t = pf.grids, pf.tree
    meta = {"version": VERSION, "next_scan": int(next_scan), "log": os.path.abspath(log),
            "updates": pf.updates, "resamplings": pf.resamplings, "tox": g.tox, "toy": g.toy,
            "tree_size": t.size, "times": dict(pf.times),
            "rng": pf.rng.bit_generator.state, "has_last_odom": pf.last_odom is not None}
    arrays = {
        "poses": pf.poses, "logw": pf.logw, "acc": pf.acc, "nodes": pf.nodes,
        "last_odom": pf.last_odom if pf.last_odom is not None else np.zeros(3),
        "pool": g.pool[: g.capacity], "lo": g.lo[: g.capacity], "ref": g.ref,
        "free_stack": g.free_stack,
        "free_top": g.free_top,
        "tables": g.tables, "tree_parent": t.parent[: t.size], "tree_pose": t.pose[: t.size],
        "tree_scan": t.scan[: t.size],
        "neff": np.asarray(history["neff"], dtype=np.float64), "scores": np.asarray(history["scores"]),
        "ancestors": np.asarray(history["ancestors"], dtype=np.int64),
    }
    path = os.path.join(out_dir, NAME)
    with atomic_open(path, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), config=np.array(cfg_toml), **arrays)
    return path


def load(out_dir):
    path = os.path.join(out_dir, NAME) if os.path.isdir(out_dir) else out_dir
    if not os.path.exists(path):
        raise InputError(f"{path}: no checkpoint to resume from (write one with --checkpoint-every N)")
    try:
        z = np.load(path, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        data = {k: z[k] for k in z.files if k not in ("meta", "config")}
        cfg_toml = str(z["config"])
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"{path}: not a readable rbpf checkpoint ({e})") from None
    if meta.get("version") != VERSION:
        raise InputError(f"{path}: checkpoint version {meta.get('version')} is not {VERSION}")
    return meta, data, cfg_toml


def restore(pf, meta, data) -> None:
    g, t = pf.grids, pf.tree
    pf.poses = data["poses"].copy()
    pf.logw = data["logw"].copy()
    pf.acc = data["acc"].copy()
    pf.nodes = data["nodes"].copy()
    pf.last_odom = data["last_odom"].copy() if meta["has_last_odom"] else None
    pf.updates, pf.resamplings = meta["updates"], meta["resamplings"]
    pf.times.update(meta["times"])
    pf.rng.bit_generator.state = meta["rng"]
    g.pool = data["pool"].copy()
    g.lo = data["lo"].copy()
    g.ref = data["ref"].copy()
    g.free_stack = data["free_stack"].copy()
    g.free_top = data["free_top"].copy()
    g.tables = data["tables"].copy()
    g.tox, g.toy = meta["tox"], meta["toy"]
    g._seen = np.zeros(g.tables.shape[1:], dtype=np.int64)
    g._epoch = 0
    n = meta["tree_size"]
    t.parent = np.empty(max(n, 16), dtype=np.int64)
    t.pose = np.empty((max(n, 16), 3))
    t.scan = np.empty(max(n, 16), dtype=np.int64)
    t.parent[:n], t.pose[:n], t.scan[:n] = data["tree_parent"], data["tree_pose"], data["tree_scan"]
    t.size = n
