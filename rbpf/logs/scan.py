"""The record every log reader yields."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Scan:
    """One laser message.

    stamp       the ipc timestamp (seconds, float)
    stamp_str   the same timestamp exactly as printed in the log (outputs echo it)
    ranges      float32 readings in metres, one per beam (NaN/inf/<=0 kept as read; the mapper ignores them)
    angles      float64 beam angles in the laser frame (radians, counter-clockwise, 0 = laser forward)
    laser_pose  (x, y, theta) of the laser in the robot frame
    odom        (x, y, theta) of the robot's odometry at the scan time
    max_range   the laser's own maximum range where the message states it, else NaN
    line        line number of the message in the log (1-based)
    """

    stamp: float
    stamp_str: str
    ranges: np.ndarray
    angles: np.ndarray
    laser_pose: np.ndarray
    odom: np.ndarray
    max_range: float
    line: int

    @property
    def n_beams(self) -> int:
        return int(self.ranges.shape[0])
