"""An exact ray caster for a scene's own geometry: the floor, boxes and upright cylinders.

A scene (:mod:`simbackend.scenes`) holds nothing but these solids: the floor plane z = 0,
boxes standing on it (yawed about the vertical; the arena's walls are boxes too), upright
cylinders and the round moving target (a cylinder). :class:`SceneCaster` finds the first
intersection of a fan of rays from one origin with all of them at once, in numpy, vectorised
over the rays and the solids: the exact geometry, no tolerance (Bullet's ``rayTestBatch``, the
other caster of :class:`simbackend.world.SimWorld`, stops its GJK ray cast within 1 mm of a
surface: a few mm of range where a beam meets a face at a shallow angle, up to ~1 cm on a
cylinder's flank; docs/scenes.md).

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
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from simbackend.scenes import BoxObstacle, Scene

__all__ = ["SceneCaster"]

FloatArray = npt.NDArray[np.float64]

_TINY = 1e-300  # stands in for a zero direction component: 1/d stays finite, signs stay right


class SceneCaster:
    """First hits of rays with a scene's floor, boxes and cylinders (see the module docstring).

    The solids' arrays are built once from ``scene``; per call only the target moves, to the
    ``target_xy_m`` the caller passes (the world's target position at that instant). Cost:
    about twenty numpy operations on (rays x solids) arrays per call, whatever the rays.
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
        if scene.target is not None:
            cylinders.append(
                (*scene.target.position_at(0.0), scene.target.radius, scene.target.height)
            )
        box = np.array(boxes, dtype=np.float64).reshape(-1, 6)
        m = box.shape[0]
        self._box_count = m
        # The three slabs of box j in columns j (its x), m + j (its y), 2m + j (world z):
        # local direction = dirs @ axes, local origin = origin @ axes - offset.
        c, s = np.cos(box[:, 2]), np.sin(box[:, 2])
        axes = np.zeros((3, 3 * m))
        axes[0, :m], axes[1, :m] = c, s
        axes[0, m : 2 * m], axes[1, m : 2 * m] = -s, c
        axes[2, 2 * m :] = 1.0
        center = np.stack([box[:, 0], box[:, 1], box[:, 5] / 2.0], axis=1)  # (m, 3)
        self._box_axes_t = np.ascontiguousarray(axes.T)  # (3m, 3)
        self._box_offset = (np.tile(center.T, 3) * axes).sum(axis=0)  # centre @ axes, (3m,)
        self._box_half = np.concatenate([box[:, 3], box[:, 4], box[:, 5] / 2.0])
        cyl = np.array(cylinders, dtype=np.float64).reshape(-1, 4)
        self._cyl_center = cyl[:, 0:2].T.copy()  # (2, k)
        self._cyl_r2 = cyl[:, 2] ** 2
        self._cyl_mid = cyl[:, 3] / 2.0  # the z slab's centre and half height, m

    def cast(
        self,
        origin_m: Sequence[float] | FloatArray,
        dirs: FloatArray,
        max_range_m: float,
        target_xy_m: tuple[float, float] | None = None,
    ) -> FloatArray:
        """Range (m) to the first hit of each ray ``origin_m + t · dirs[i]``, ``inf`` if none
        lies in (0, ``max_range_m``]. ``origin_m`` (3,) world; ``dirs`` (N, 3) unit vectors,
        world; ``target_xy_m`` the target's centre now (required when the scene has one)."""
        origin = np.asarray(origin_m, dtype=np.float64)
        # Rays along the last axis, solids along the first: contiguous rows, cheap reductions.
        d = np.ascontiguousarray(np.asarray(dirs, dtype=np.float64).T)  # (3, N)
        dz = d[2].copy()
        dz[dz == 0.0] = _TINY
        inv_dz = 1.0 / dz
        # The floor (two-sided): t where z = 0.
        t_floor = -float(origin[2]) * inv_dz
        best = np.where(t_floor > 0.0, t_floor, np.inf)
        if self._box_count:
            np.minimum(best, self._cast_boxes(origin, d), out=best)
        if self._cyl_r2.size:
            if self._has_target:
                if target_xy_m is None:
                    raise ValueError("the scene has a target: pass target_xy_m")
                self._cyl_center[:, -1] = target_xy_m
            np.minimum(best, self._cast_cylinders(origin, d, inv_dz), out=best)
        best[best > max_range_m] = np.inf
        return best

    def _cast_boxes(self, origin: FloatArray, d: FloatArray) -> FloatArray:
        m = self._box_count
        axes_t = self._box_axes_t  # (3m, 3)
        local_o = (axes_t @ origin - self._box_offset)[:, None]  # (3m, 1)
        local_d = axes_t @ d  # (3m, N)
        local_d[local_d == 0.0] = _TINY
        inv = np.divide(1.0, local_d, out=local_d)
        half = self._box_half[:, None]
        a = (-half - local_o) * inv
        b = (half - local_o) * inv
        t_in = np.minimum(a, b)
        t_out = np.maximum(a, b, out=a)
        t_in = np.maximum(np.maximum(t_in[:m], t_in[m : 2 * m]), t_in[2 * m :])
        t_out = np.minimum(np.minimum(t_out[:m], t_out[m : 2 * m]), t_out[2 * m :])
        return _first_entry(t_in, t_out)

    def _cast_cylinders(self, origin: FloatArray, d: FloatArray, inv_dz: FloatArray) -> FloatArray:
        rel = origin[:2, None] - self._cyl_center  # (2, k)
        dx, dy = d[0], d[1]
        # |rel + t d_xy|^2 = R^2: a t^2 + 2 b t + c = 0 with a = |d_xy|^2 per ray; a vertical
        # ray (a = 0) gets a tiny a: inside the radius (c < 0) its side interval is huge.
        inv_a = 1.0 / np.maximum(dx * dx + dy * dy, _TINY)
        b = rel.T @ d[:2]  # (k, N)
        c = (np.einsum("ij,ij->j", rel, rel) - self._cyl_r2)[:, None]
        disc = b * b - c * (1.0 / inv_a)
        root = np.sqrt(np.maximum(disc, 0.0))
        side_in = (-b - root) * inv_a
        side_out = (root - b) * inv_a
        side_in[disc < 0.0] = np.inf  # the ray misses the side
        mid = self._cyl_mid[:, None]
        lo = float(origin[2]) - mid
        za = (-mid - lo) * inv_dz
        zb = (mid - lo) * inv_dz
        t_in = np.maximum(np.minimum(za, zb), side_in)
        t_out = np.minimum(np.maximum(za, zb), side_out)
        return _first_entry(t_in, t_out)


def _first_entry(t_in: FloatArray, t_out: FloatArray) -> FloatArray:
    """Per ray (N,), the nearest entry t > 0 over the solids (M, N); ``inf`` if none.

    A solid is hit where the slab intervals overlap (t_in <= t_out) ahead of the origin
    (t_in > 0); an origin inside it (t_in <= 0 <= t_out) does not count (as in Bullet)."""
    t_in[(t_in > t_out) | (t_in <= 0.0)] = np.inf
    return np.asarray(t_in.min(axis=0), dtype=np.float64)
