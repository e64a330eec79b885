"""Levelling a tilted scan with the IMU's roll and pitch.

The creeping gait tilts the head: pitch stays within a degree or two with the neck levelling
it, but turning rolls the head by 8-16° (DESIGN §7) and no joint can undo that. A tilted 2D
LiDAR sweeps a cone, not a plane: beams on the low side reach the floor a metre or two away and
beams on the high side hit walls higher up. Matching such a scan as if it were level drags the
pose. So each beam is rotated into the gravity-levelled frame with the head's roll and pitch at
its own time: end points that lie on (or near) the floor are dropped, and the rest are projected
onto the horizontal plane, which is exact for the vertical walls and obstacles of indoor scenes.

Rotation: ZYX Euler angles (DESIGN §5), so a laser-frame direction u maps to the levelled
frame as Ry(pitch) · Rx(roll) · u (positive pitch = nose down, positive roll = left side up).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from onboard.datatypes import FloatArray


def level_points(
    points: FloatArray,
    roll_rad: FloatArray,
    pitch_rad: FloatArray,
    *,
    lidar_height_m: float,
    floor_margin_m: float,
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Project laser-frame end points (n × 2, metres) onto the levelled horizontal plane.

    ``roll_rad`` and ``pitch_rad`` hold the head's attitude at each beam's time (n,).
    Returns the projected points of the beams kept and the mask of those beams: a beam is
    dropped when its end point lies lower than ``floor_margin_m`` above the floor, the floor
    being ``lidar_height_m`` below the LiDAR.
    """
    x, y = points[:, 0], points[:, 1]
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    # Ry(pitch) @ Rx(roll) @ (x, y, 0)
    lx = cp * x + sp * sr * y
    ly = cr * y
    lz = -sp * x + cp * sr * y
    keep = lz > -(lidar_height_m - floor_margin_m)
    out = np.empty((int(keep.sum()), 2), dtype=np.float64)
    out[:, 0] = lx[keep]
    out[:, 1] = ly[keep]
    return out, keep
