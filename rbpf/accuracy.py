"""The relations metric of Kuemmerle et al. 2009, "On measuring the accuracy of SLAM algorithms".

For each relation (t1, t2, delta*), the estimated relative pose delta = x_t1^-1 (+) x_t2 is compared with
delta*: the error e = delta*^-1 (+) delta; translational error |e_xy| (m), rotational error |e_theta| (deg).
Reported: mean and standard deviation of the absolute and the squared errors over the relations whose two
timestamps are both in the trajectory (matched exactly, as the printed strings; 6-decimal rounding
otherwise), and the coverage matched / total.
"""

from __future__ import annotations

import math

import numpy as np

from rbpf.errors import InputError
from rbpf.outputs import read_trajectory, text_rows
from rbpf.poses import relative


def _key(s: str) -> str:
    try:
        return f"{float(s):.6f}"
    except ValueError:
        return s


def _seconds(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return math.nan


def read_relations(path):
    """(t1, t2, x, y, yaw) of each line of a relations file ``t1 t2 x y z roll pitch yaw``."""
    rows = []
    for n, tok in text_rows(path, 8, "t1 t2 x y z roll pitch yaw"):
        try:
            vals = [float(v) for v in (tok[2], tok[3], tok[7])]
        except ValueError:
            raise InputError(f"{path}:{n}: a field is not a number") from None
        rows.append((tok[0], tok[1], *vals))
    if not rows:
        raise InputError(f"{path}: no relations")
    return rows


def relation_errors(stamps, poses, relations):
    """(t1, t2, translational error m, rotational error deg) arrays over the relations whose two stamps the
    trajectory has."""
    index = {}
    for s, p in zip(stamps, poses):
        index.setdefault(s, p)
        index.setdefault(_key(s), p)
    rows = []
    for t1, t2, x, y, yaw in relations:
        a = index.get(t1, index.get(_key(t1)))
        b = index.get(t2, index.get(_key(t2)))
        if a is None or b is None:
            continue
        d = relative(a, b)
        # error transform: delta*^-1 (+) delta
        ex, ey, et = relative((x, y, yaw), (d[0], d[1], d[2]))
        rows.append((_seconds(t1), _seconds(t2), math.hypot(ex, ey), abs(math.degrees(et))))
    r = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return r[:, 0], r[:, 1], r[:, 2], r[:, 3]


def evaluate(stamps, poses, relations) -> dict:
    _, _, te, re = relation_errors(stamps, poses, relations)
    out = {"total": len(relations), "matched": int(te.size),
           "coverage": te.size / len(relations) if relations else 0.0}
    if te.size == 0:
        raise InputError("no relation's timestamps are in the trajectory (coverage 0)")
    out.update(trans_mean=float(te.mean()), trans_std=float(te.std()), trans2_mean=float((te ** 2).mean()),
               trans2_std=float((te ** 2).std()), rot_mean=float(re.mean()), rot_std=float(re.std()),
               rot2_mean=float((re ** 2).mean()), rot2_std=float((re ** 2).std()))
    return out


def evaluate_files(trajectory_path, relations_path) -> dict:
    stamps, poses = read_trajectory(trajectory_path)
    return evaluate(stamps, poses, read_relations(relations_path))
