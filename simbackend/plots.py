"""The two pictures of a mission, like the paper's: the map with the planned and the true head
path (its Fig. 8), and the cross-track error over time (its Fig. 10). Headless (Agg)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView

FloatArray = npt.NDArray[np.float64]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_map(
    out: Path,
    view: OccupancyView | None,
    *,
    planned: Sequence[FloatArray],
    true_xy: FloatArray,
    slam_xy: FloatArray | None = None,
    goals: Sequence[tuple[float, float]] = (),
    obstacles_outline: Sequence[FloatArray] = (),
    title: str = "",
    goal_label: str = "goal",
) -> Path:
    """Map (grey unknown, white free, black occupied), planned paths, true and SLAM head paths."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
    if view is not None:
        img = np.full(view.cells.shape, 0.75)
        img[view.cells == 0] = 1.0
        img[view.cells == CELL_OCCUPIED] = 0.0
        img[view.cells == CELL_UNKNOWN] = 0.78
        rows, cols = view.shape
        extent = (
            view.origin_x_m,
            view.origin_x_m + cols * view.resolution_m,
            view.origin_y_m,
            view.origin_y_m + rows * view.resolution_m,
        )
        ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower", extent=extent)
    for poly in obstacles_outline:
        ax.plot(poly[:, 0], poly[:, 1], color="tab:brown", lw=0.8, alpha=0.6)
    for i, curve in enumerate(planned):
        ax.plot(
            curve[:, 0],
            curve[:, 1],
            color="tab:blue",
            lw=1.2,
            ls="--",
            label="planned path" if i == 0 else None,
        )
    if true_xy.size:
        ax.plot(true_xy[:, 0], true_xy[:, 1], color="tab:red", lw=1.2, label="true head path")
    if slam_xy is not None and slam_xy.size:
        ax.plot(
            slam_xy[:, 0], slam_xy[:, 1], color="tab:green", lw=0.8, alpha=0.8, label="SLAM pose"
        )
    for j, (gx, gy) in enumerate(goals):
        ax.plot(
            gx, gy, marker="*", ms=12, color="gold", mec="k", label=goal_label if j == 0 else None
        )
    if true_xy.size:
        ax.plot(true_xy[0, 0], true_xy[0, 1], "o", color="tab:red", ms=5, label="start")
    xs = [true_xy[:, 0]] if true_xy.size else []
    ys = [true_xy[:, 1]] if true_xy.size else []
    for c in planned:
        xs.append(c[:, 0])
        ys.append(c[:, 1])
    if view is not None:
        known = np.nonzero(view.cells != CELL_UNKNOWN)
        if known[0].size:
            res = view.resolution_m
            xs.append(np.asarray(view.origin_x_m + (known[1] + 0.5) * res, dtype=np.float64))
            ys.append(np.asarray(view.origin_y_m + (known[0] + 0.5) * res, dtype=np.float64))
    if xs:
        allx, ally = np.concatenate(xs), np.concatenate(ys)
        pad = 0.3
        ax.set_xlim(float(allx.min()) - pad, float(allx.max()) + pad)
        ax.set_ylim(float(ally.min()) - pad, float(ally.max()) + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_coverage(
    out: Path,
    coverage: Sequence[tuple[float, float, float]],
    *,
    title: str = "",
) -> Path:
    """An exploration's coverage and map accuracy (%) against simulated time."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=120)
    if coverage:
        t = [c[0] for c in coverage]
        ax.plot(t, [100 * c[1] for c in coverage], color="tab:blue", label="coverage")
        ax.plot(t, [100 * c[2] for c in coverage], color="tab:orange", label="map accuracy")
    ax.axhline(95.0, color="k", lw=0.6, ls=":")
    ax.set_ylim(0, 102)
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("%")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_tracking_error(
    out: Path, times_s: FloatArray, errors_m: FloatArray, *, title: str = ""
) -> Path:
    """Cross-track error (cm) over time (s), with its mean."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=120)
    if times_s.size:
        ax.plot(times_s, errors_m * 100.0, lw=0.9, color="tab:red", label="cross-track error")
        ax.axhline(
            float(np.mean(errors_m)) * 100.0,
            color="k",
            ls="--",
            lw=0.8,
            label=f"mean {np.mean(errors_m) * 100:.2f} cm",
        )
        ax.legend(loc="upper right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no tracking samples", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("error (cm)")
    ax.set_ylim(bottom=0.0)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
