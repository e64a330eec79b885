"""Map files and pictures on the host: ROS map_server PGM + YAML, and a PNG of map, path, pose.

matplotlib is imported only by ``render_png`` (the ``host`` extra).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

from hostlink.mapstate import MapSnapshot
from protocol.mapfile import encode_map
from protocol.uplink import PathMessage, Pose


class RenderUnavailable(Exception):
    """matplotlib is not installed."""


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_map_files(snapshot: MapSnapshot, yaml_path: Path) -> Path:
    """Write ``NAME.pgm`` beside ``NAME.yaml`` (atomically); returns the PGM path."""
    pgm_path = yaml_path.with_suffix(".pgm")
    pgm, yaml_text = encode_map(
        snapshot.cells,
        snapshot.resolution_m,
        snapshot.origin_x_m,
        snapshot.origin_y_m,
        pgm_path.name,
    )
    _write_atomic(pgm_path, pgm)
    _write_atomic(yaml_path, yaml_text.encode())
    return pgm_path


def render_png(
    snapshot: MapSnapshot, png_path: Path, path: PathMessage | None, pose: Pose | None
) -> None:
    """Draw the map (white free, black occupied, grey unknown; world metres on the axes), the
    planned curve and the robot's pose, into ``png_path``."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise RenderUnavailable(
            "map show needs matplotlib: pip install 'snake-onboard[host]'"
        ) from None
    import numpy as np

    cells = snapshot.cells
    shade = np.full(cells.shape, 0.75)
    shade[cells == 0] = 1.0
    shade[cells >= 50] = 0.0
    h, w = cells.shape
    extent = (
        snapshot.origin_x_m,
        snapshot.origin_x_m + w * snapshot.resolution_m,
        snapshot.origin_y_m,
        snapshot.origin_y_m + h * snapshot.resolution_m,
    )
    fig, ax = plt.subplots(figsize=(8, 8 * h / max(w, 1) + 0.5))
    try:
        ax.imshow(shade, cmap="gray", vmin=0, vmax=1, origin="lower", extent=extent)
        if path is not None and path.curve:
            xs, ys = zip(*path.curve, strict=True)
            ax.plot(xs, ys, "-", color="tab:blue", lw=1.5, label="path")
        if path is not None and path.waypoints:
            xs, ys = zip(*path.waypoints, strict=True)
            ax.plot(xs, ys, "o", color="tab:orange", ms=3, label="waypoints")
        if pose is not None:
            ax.plot([pose.x_m], [pose.y_m], "o", color="tab:red", label="robot")
            arrow_m = 10 * snapshot.resolution_m
            dx, dy = arrow_m * math.cos(pose.yaw_rad), arrow_m * math.sin(pose.yaw_rad)
            ax.arrow(pose.x_m, pose.y_m, dx, dy, color="tab:red", width=arrow_m / 10)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        ax.set_title(f"map version {snapshot.version}")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right")
        fig.savefig(png_path, dpi=100)
    finally:
        plt.close(fig)
