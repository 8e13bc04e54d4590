"""Rotation conversions that need nothing else of robocal (the URDF reader uses them without loading the model)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike


def rpy_of(R: ArrayLike) -> tuple[float, float, float]:
    """Fixed-axis roll, pitch, yaw (rad) with R = Rz(y)·Ry(p)·Rx(r): the inverse of robocal.kinematics.rpy_matrix (which takes
    degrees), as URDF writes it. At the gimbal (p = ±90°) only r − y or r + y is defined: all of it goes in r."""
    R_ = np.asarray(R, dtype=float)
    sp = -float(R_[2, 0])
    cp = math.hypot(float(R_[0, 0]), float(R_[1, 0]))
    p = math.atan2(sp, cp)
    if cp > 1e-9:
        r = math.atan2(float(R_[2, 1]), float(R_[2, 2]))
        y = math.atan2(float(R_[1, 0]), float(R_[0, 0]))
    else:
        y = 0.0
        r = math.atan2(float(R_[0, 1]), float(R_[1, 1])) if sp > 0 else math.atan2(-float(R_[0, 1]), float(R_[1, 1]))
    return r, p, y
