"""Undo the motion distortion of a scan whose beams were measured at different times.

A revolution takes about 0.1 s; the laser moves and turns meanwhile, so beam i, measured at t_i,
was taken from the pose P(t_i) rather than from the pose P(t_e) at the scan's stamp (its last
beam). With the laser's motion relative to P(t_e) written as a rotation δψ_i and a translation
δp_i, the end point seen from P(t_e) is  q_i = δp_i + R(δψ_i)·p_i.  δψ_i comes from the gyro's
yaw track when it covers the scan, else from the estimated yaw rate; δp_i = v·(t_i − t_e) with v
the laser's velocity in its own frame (constant over the revolution).
"""

from __future__ import annotations

import numpy as np

from onboard.datatypes import FloatArray


def deskew_points(
    points: FloatArray,
    dt_s: FloatArray,
    yaw_offset_rad: FloatArray,
    velocity_laser_mps: tuple[float, float],
) -> FloatArray:
    """End points (n, 2), laser frame at the scan stamp, from points (n, 2) in the beam frames.

    ``dt_s`` (n,) beam time minus stamp (seconds, ≤ 0); ``yaw_offset_rad`` (n,) the laser's yaw
    at each beam minus its yaw at the stamp; ``velocity_laser_mps`` the laser's (vx, vy) in its
    frame at the stamp.
    """
    c, s = np.cos(yaw_offset_rad), np.sin(yaw_offset_rad)
    px, py = points[:, 0], points[:, 1]
    out = np.empty_like(points)
    out[:, 0] = c * px - s * py + velocity_laser_mps[0] * dt_s
    out[:, 1] = s * px + c * py + velocity_laser_mps[1] * dt_s
    return out
