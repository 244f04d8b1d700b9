"""The occupancy rules every map shares: log-odds to probability, and the thresholds at which a cell is called
occupied or free (ROS map_server's defaults; the mapper also stops no-return rays at the occupied one)."""

from __future__ import annotations

import math

import numpy as np

OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196


def probability(lo, out=None):
    """Occupancy probability from log-odds: p = 1 - 1 / (1 + exp(l)) (arrays or numbers); with ``out`` (an
    array, ``lo`` itself allowed), computed into it step by step, with no temporary the size of the map."""
    if out is not None:
        np.exp(lo, out=out)
        np.add(out, 1.0, out=out)
        np.divide(1.0, out, out=out)
        return np.subtract(1.0, out, out=out)
    if isinstance(lo, np.ndarray):
        return 1.0 - 1.0 / (1.0 + np.exp(lo))
    return 1.0 - 1.0 / (1.0 + math.exp(lo))


def log_odds(p: float) -> float:
    """The log-odds of probability p."""
    return math.log(p / (1.0 - p))
