"""The particles' paths as one shared ancestry tree: each node is a pose at an update and its parent.

Resampling only copies node ids (O(particles)); a shared prefix is stored once; ``prune`` drops the nodes no
particle descends from.
"""

from __future__ import annotations

import numpy as np


class PathTree:
    def __init__(self, capacity: int = 4096):
        self.parent = np.empty(capacity, dtype=np.int64)
        self.pose = np.empty((capacity, 3), dtype=np.float64)
        self.scan = np.empty(capacity, dtype=np.int64)    # index of the scan (in read order) of this node
        self.size = 0

    def _grow(self, need):
        cap = self.parent.shape[0]
        if self.size + need <= cap:
            return
        new = max(2 * cap, self.size + need)
        for name in ("parent", "scan"):
            a = np.empty(new, dtype=np.int64)
            a[:self.size] = getattr(self, name)[:self.size]
            setattr(self, name, a)
        p = np.empty((new, 3))
        p[:self.size] = self.pose[:self.size]
        self.pose = p

    @property
    def nbytes(self) -> int:
        """Bytes of the tree's arrays (their capacity)."""
        return self.parent.nbytes + self.pose.nbytes + self.scan.nbytes

    def extend(self, parents: np.ndarray, poses: np.ndarray, scan_index: int) -> np.ndarray:
        """New nodes, one per particle, children of ``parents`` (-1 for roots); returns their ids."""
        n = parents.shape[0]
        self._grow(n)
        ids = np.arange(self.size, self.size + n)
        self.parent[ids] = parents
        self.pose[ids] = poses
        self.scan[ids] = scan_index
        self.size += n
        return ids

    def path(self, leaf: int):
        """(scan indices, poses) from the root to ``leaf``."""
        out = []
        k = int(leaf)
        while k >= 0:
            out.append(k)
            k = int(self.parent[k])
        out.reverse()
        idx = np.array(out, dtype=np.int64)
        return self.scan[idx].copy(), self.pose[idx].copy()

    def prune(self, leaves: np.ndarray) -> np.ndarray:
        """Keep only ancestors of ``leaves``; returns the leaves' new ids."""
        keep = np.zeros(self.size, dtype=bool)
        stack = list(np.unique(leaves))
        while stack:
            k = stack.pop()
            while k >= 0 and not keep[k]:
                keep[k] = True
                k = int(self.parent[k])
        old = np.nonzero(keep)[0]
        remap = np.full(self.size, -1, dtype=np.int64)
        remap[old] = np.arange(old.size)
        par = self.parent[old]
        self.parent[:old.size] = np.where(par >= 0, remap[np.maximum(par, 0)], -1)
        self.pose[:old.size] = self.pose[old]
        self.scan[:old.size] = self.scan[old]
        self.size = old.size
        return remap[leaves]

    def distinct_ancestors(self, leaves: np.ndarray, depth: int) -> int:
        """How many distinct nodes the leaves have ``depth`` generations back."""
        k = np.asarray(leaves, dtype=np.int64).copy()
        for _ in range(depth):
            p = self.parent[k]
            k = np.where(p >= 0, p, k)
        return int(np.unique(k).size)
