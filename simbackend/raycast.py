"""An exact ray caster for a scene's own geometry: the floor, boxes and upright cylinders.

A scene (:mod:`simbackend.scenes`) holds nothing but these solids: the floor plane z = 0,
boxes standing on it (yawed about the vertical; the arena's walls are boxes too), upright
cylinders and the round moving target (a cylinder). :class:`SceneCaster` finds the first
intersection of a fan of rays from one origin with all of them at once, in numpy, vectorised
over the rays and the solids: the exact geometry, no tolerance (Bullet's ``rayTestBatch``,
behind the other LiDAR caster, :mod:`simbackend.lidarcast.bullet`, stops its GJK ray cast
within 1 mm of a surface: a few mm of range where a beam meets a face at a shallow angle, up
to ~1 cm on a cylinder's flank; docs/scenes.md). :mod:`simbackend.lidarcast.analytic` casts
the LiDAR's beams with it.

Every solid is the intersection of slabs: a box the three slabs of its own frame, a cylinder
the infinite upright cylinder and the slab 0 <= z <= height. A ray o + t·d (t >= 0, d a unit
vector) meets a slab over an interval [t_in, t_out] (the quadratic for the cylinder's side);
it meets the solid where the intervals overlap, first at ``max(t_in)`` (Kay & Kajiya's slab
test, "Ray tracing complex scenes", SIGGRAPH 1986). The robot is not part of the scene, so
rays never hit it. Conventions that mirror Bullet, so the two casters agree:

* a ray whose origin lies inside a solid does not hit that solid (it sees what lies beyond);
* the floor is two-sided: a ray from below z = 0 going up hits it;
* the hit is the first one on (0, max_range]; ``inf`` when nothing lies within it.

Units: metres; the world frame of :mod:`simbackend.world` (z up, the floor at z = 0).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from simbackend.scenes import BoxObstacle, Scene

__all__ = ["SceneCaster"]

FloatArray = npt.NDArray[np.float64]

_TINY = 1e-300  # stands in for a zero direction component: 1/d stays finite, signs stay right


class SceneCaster:
    """First hits of rays with a scene's floor, boxes and cylinders (see the module docstring).

    The solids' arrays are built once from ``scene``; per call only the target moves, to the
    ``target_xy_m`` the caller passes (where the target was when each ray left). Every ray may
    have its own origin, so the beams of many instants go in one call; the arithmetic is
    elementwise, so a ray's range does not depend on the other rays of the call (bit for bit).
    """

    def __init__(self, scene: Scene) -> None:
        # Boxes as (cx, cy, yaw, half x, half y, height), the walls first.
        boxes = [(cx, cy, 0.0, hx, hy, h) for cx, cy, hx, hy, h in scene.arena.wall_boxes()]
        cylinders: list[tuple[float, float, float, float]] = []  # (cx, cy, radius, height)
        for obs in scene.obstacles:
            if isinstance(obs, BoxObstacle):
                sx_, sy_, sz_ = obs.size
                boxes.append((*obs.center, math.radians(obs.yaw_deg), sx_ / 2.0, sy_ / 2.0, sz_))
            else:
                cylinders.append((*obs.center, obs.radius, obs.height))
        self._has_target = scene.target is not None
        if scene.target is not None:  # the last cylinder; its centre comes with each call
            cylinders.append((math.nan, math.nan, scene.target.radius, scene.target.height))
        # Columns (M, 1): one row per solid, broadcast against the rays (1, N). Boxes whose
        # yaw is exactly 0 (the walls, most obstacles) come first, as many as
        # ``_aligned_count``: in their frame the rays need no rotation (a rotation by 0 is
        # exact: x·1 + y·0 = x), which saves most of the arithmetic per box and ray.
        boxes.sort(key=lambda b: b[2] != 0.0)
        box = np.array(boxes, dtype=np.float64).reshape(-1, 6).T[:, :, None]
        self._box_count = box.shape[1]
        self._aligned_count = sum(1 for b in boxes if b[2] == 0.0)
        self._box_cx, self._box_cy = box[0], box[1]
        self._box_cos, self._box_sin = np.cos(box[2]), np.sin(box[2])
        self._box_hx, self._box_hy, self._box_h = box[3], box[4], box[5]
        cyl = np.array(cylinders, dtype=np.float64).reshape(-1, 4).T[:, :, None]
        self._cyl_count = cyl.shape[1]
        self._cyl_cx, self._cyl_cy = cyl[0], cyl[1]
        self._cyl_r2 = cyl[2] ** 2
        self._cyl_h = cyl[3]

    def cast(
        self,
        origin_m: npt.ArrayLike,
        dirs: FloatArray,
        max_range_m: float | FloatArray,
        target_xy_m: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """Range (m) to the first hit of each ray ``origin + t · dirs[i]``, ``inf`` if none
        lies in (0, ``max_range_m``]. ``origin_m`` (3,) for all rays or (N, 3), world;
        ``dirs`` (N, 3) unit vectors, world; ``max_range_m`` a number or one per ray;
        ``target_xy_m`` the target's centre, (2,) or (N, 2) (required when the scene has one).
        """
        o = np.asarray(origin_m, dtype=np.float64)
        o = o.reshape(3, 1) if o.ndim == 1 else np.ascontiguousarray(o.T)  # (3, 1 or N)
        d = np.ascontiguousarray(np.asarray(dirs, dtype=np.float64).T)  # (3, N)
        dz = d[2].copy()
        dz[dz == 0.0] = _TINY
        inv_dz = 1.0 / dz
        # The floor (two-sided): t where z = 0.
        t_floor = -o[2] * inv_dz
        best = np.where(t_floor > 0.0, t_floor, np.inf)
        if self._box_count:
            np.minimum(best, self._cast_boxes(o, d, inv_dz, t_floor), out=best)
        if self._cyl_count:
            cx, cy = self._cyl_cx, self._cyl_cy
            if self._has_target:
                if target_xy_m is None:
                    raise ValueError("the scene has a target: pass target_xy_m")
                t = np.asarray(target_xy_m, dtype=np.float64)
                t = t.reshape(2, 1) if t.ndim == 1 else t.T  # (2, 1 or N)
                cx = np.concatenate(
                    [np.broadcast_to(cx[:-1], (cx.shape[0] - 1, t.shape[1])), t[:1]]
                )
                cy = np.concatenate(
                    [np.broadcast_to(cy[:-1], (cy.shape[0] - 1, t.shape[1])), t[1:]]
                )
            np.minimum(best, self._cast_cylinders(o, d, inv_dz, t_floor, cx, cy), out=best)
        best[best > max_range_m] = np.inf
        return best

    def _cast_boxes(
        self, o: FloatArray, d: FloatArray, inv_dz: FloatArray, t_floor: FloatArray
    ) -> FloatArray:
        k = self._aligned_count
        best: FloatArray | None = None
        if k:  # yaw 0: the box's frame is the world's, shifted
            rays = (d[0].copy(), d[1].copy())  # one row for all boxes
            best = self._box_slabs(o, slice(0, k), inv_dz, t_floor, None, rays)
        if k < self._box_count:
            rotated = slice(k, None)
            c, s = self._box_cos[rotated], self._box_sin[rotated]
            rays = (c * d[0] + s * d[1], c * d[1] - s * d[0])
            hits = self._box_slabs(o, rotated, inv_dz, t_floor, (c, s), rays)
            best = hits if best is None else np.minimum(best, hits, out=best)
        assert best is not None
        return best

    def _box_slabs(
        self,
        o: FloatArray,
        boxes: slice,
        inv_dz: FloatArray,
        t_floor: FloatArray,
        rotation: tuple[FloatArray, FloatArray] | None,
        rays: tuple[FloatArray, FloatArray],
    ) -> FloatArray:
        """First entries (N,) into ``boxes``; ``rotation`` their (cos, sin) of yaw (None for
        yaw 0), ``rays`` the directions' x and y in their frames (overwritten here)."""
        rx, ry = o[0] - self._box_cx[boxes], o[1] - self._box_cy[boxes]
        if rotation is None:
            lx, ly = rx, ry
        else:
            c, s = rotation
            lx, ly = c * rx + s * ry, c * ry - s * rx  # the origin in each box's frame
        t_in, t_out = _slab(o[2], self._box_h[boxes], inv_dz, t_floor)
        for lo, ld, h in (
            (lx, rays[0], self._box_hx[boxes]),
            (ly, rays[1], self._box_hy[boxes]),
        ):
            ld[ld == 0.0] = _TINY
            inv = np.divide(1.0, ld, out=ld)
            a = (-h - lo) * inv
            b = (h - lo) * inv
            np.maximum(t_in, np.minimum(a, b), out=t_in)
            np.minimum(t_out, np.maximum(a, b, out=a), out=t_out)
        return _first_entry(t_in, t_out)

    def _cast_cylinders(
        self,
        o: FloatArray,
        d: FloatArray,
        inv_dz: FloatArray,
        t_floor: FloatArray,
        cx: FloatArray,
        cy: FloatArray,
    ) -> FloatArray:
        rx, ry = o[0] - cx, o[1] - cy  # (k, 1 or N)
        dx, dy = d[0], d[1]
        # |r + t d_xy|^2 = R^2: a t^2 + 2 b t + c = 0 with a = |d_xy|^2 per ray; a vertical
        # ray (a = 0) gets a tiny a: inside the radius (c < 0) its side interval is huge.
        a = np.maximum(dx * dx + dy * dy, _TINY)
        inv_a = 1.0 / a
        b = dx * rx + dy * ry  # (k, N)
        c = rx * rx + ry * ry - self._cyl_r2
        disc = b * b - c * a
        root = np.sqrt(np.maximum(disc, 0.0))
        side_in = (-b - root) * inv_a
        side_out = (root - b) * inv_a
        side_in[disc < 0.0] = np.inf  # the ray misses the side
        t_in, t_out = _slab(o[2], self._cyl_h, inv_dz, t_floor)
        np.maximum(t_in, side_in, out=t_in)
        np.minimum(t_out, side_out, out=t_out)
        return _first_entry(t_in, t_out)


def _slab(
    oz: FloatArray, height: FloatArray, inv_dz: FloatArray, t_floor: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The interval (t_in, t_out) (M, N) of each ray in each solid's slab 0 <= z <= height:
    ``t_floor`` where the ray meets z = 0 (N,), ``height`` (M, 1), ``oz`` (1 or N,)."""
    t_top = (height - oz) * inv_dz
    return np.minimum(t_floor, t_top), np.maximum(t_floor, t_top)


def _first_entry(t_in: FloatArray, t_out: FloatArray) -> FloatArray:
    """Per ray (N,), the nearest entry t > 0 over the solids (M, N); ``inf`` if none.

    A solid is hit where the slab intervals overlap (t_in <= t_out) ahead of the origin
    (t_in > 0); an origin inside it (t_in <= 0 <= t_out) does not count (as in Bullet)."""
    t_in[(t_in > t_out) | (t_in <= 0.0)] = np.inf
    return np.asarray(t_in.min(axis=0), dtype=np.float64)
