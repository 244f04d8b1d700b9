"""Effective sample size and systematic resampling."""

from __future__ import annotations

import numpy as np


def normalized(log_w: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """Normalised weights exp(gain (w - max w))."""
    w = np.exp(gain * (log_w - log_w.max()))
    return w / w.sum()


def neff(w: np.ndarray) -> float:
    """Effective sample size 1 / sum w^2 of normalised weights."""
    return float(1.0 / np.sum(w * w))


def systematic(w: np.ndarray, rng: np.random.Generator, count: int | None = None) -> np.ndarray:
    """Systematic resampling: ``count`` (default N) parent indices, particle k copied floor or ceil of
    count w_k times."""
    n = w.shape[0] if count is None else int(count)
    c = np.cumsum(w)
    c[-1] = 1.0
    u = (rng.random() + np.arange(n)) / n
    return np.searchsorted(c, u, side="right").astype(np.int64)
