"""A sweep's plots: each figure against each swept key, and a heat map for two keys."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["plot_summary"]


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _mean(values: Sequence[float]) -> float:
    return sum(values) / len(values) if values else math.nan


def plot_summary(
    summary: Sequence[dict[str, Any]], keys: Sequence[str], out_dir: Path
) -> list[Path]:
    """``plot_KEY.png`` per key (success rate and tracking max, one line per combination of
    the other keys) and ``heatmap.png`` for two keys."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    for key in keys:
        others = [k for k in keys if k != key]
        values = list(dict.fromkeys(row[key] for row in summary))
        xs: list[Any] = values if _numeric(values) else list(range(len(values)))
        fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(10, 4))
        lines: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
        for row in summary:
            lines.setdefault(tuple(row[k] for k in others), []).append(row)
        for other, rows in lines.items():
            by_value = {row[key]: row for row in rows}
            label = ", ".join(f"{k}={v}" for k, v in zip(others, other, strict=True)) or None
            pts = [(x, by_value[v]) for x, v in zip(xs, values, strict=True) if v in by_value]
            ax_s.plot(
                [x for x, _ in pts], [100 * r["success_rate"] for _, r in pts], "o-", label=label
            )
            means = [
                r["te_max_cm_mean"] if r["te_max_cm_mean"] is not None else math.nan for _, r in pts
            ]
            sds = [r["te_max_cm_sd"] or 0.0 for _, r in pts]
            ax_t.errorbar([x for x, _ in pts], means, yerr=sds, fmt="o-", capsize=3, label=label)
        for ax, ylabel in ((ax_s, "success (%)"), (ax_t, "cross-track max (cm), mean ± sd")):
            ax.set_xlabel(key)
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            if not _numeric(values):
                ax.set_xticks(xs, [str(v) for v in values])
        ax_s.set_ylim(-5, 105)
        if others:
            ax_t.legend(fontsize=7)
        fig.suptitle(f"sweep over {key}")
        fig.tight_layout()
        path = out_dir / f"plot_{key.replace('.', '_')}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    if len(keys) == 2:
        written.append(_heatmap(summary, keys, out_dir, plt))
    return written


def _cell(row: dict[str, Any] | None, column: str, scale: float) -> float:
    if row is None or row[column] is None:
        return math.nan
    return float(row[column]) * scale


def _heatmap(
    summary: Sequence[dict[str, Any]], keys: Sequence[str], out_dir: Path, plt: Any
) -> Path:
    kx, ky = keys
    xs = list(dict.fromkeys(row[kx] for row in summary))
    ys = list(dict.fromkeys(row[ky] for row in summary))
    cell = {(row[kx], row[ky]): row for row in summary}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    panels = (
        ("success (%)", "success_rate", 100.0, "RdYlGn", (0.0, 100.0)),
        ("cross-track max (cm), mean", "te_max_cm_mean", 1.0, "viridis_r", (None, None)),
    )
    for ax, (title, column, scale, cmap, (vmin, vmax)) in zip(axes, panels, strict=True):
        grid = [[_cell(cell.get((x, y)), column, scale) for x in xs] for y in ys]
        im = ax.imshow(grid, origin="lower", cmap=cmap, aspect="auto", vmin=vmin, vmax=vmax)
        ax.set_xticks(range(len(xs)), [str(x) for x in xs])
        ax.set_yticks(range(len(ys)), [str(y) for y in ys])
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        ax.set_title(title)
        for j, row in enumerate(grid):
            for i, v in enumerate(row):
                if not math.isnan(v):
                    # dark text on light cells, light on dark ones
                    r, g, b, _ = im.cmap(im.norm(v))
                    shade = "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"
                    ax.text(i, j, f"{v:.2f}", ha="center", va="center", fontsize=8, color=shade)
        fig.colorbar(im, ax=ax)
    fig.tight_layout()
    path = out_dir / "heatmap.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
