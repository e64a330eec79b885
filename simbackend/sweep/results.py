"""A sweep's results: every run in one table, a summary per parameter combination, plots.

Written into the sweep's directory:

* ``results.csv``: one row per run: its id, scene, seed, every swept parameter, status, and the
  report's figures (success, goals, collisions, cross-track mean / p95 / max and SLAM ATE rmse /
  max in cm, head pitch p95 in degrees, simulated and wall seconds, × real time);
* ``summary.csv`` and ``summary.md``: one row per parameter combination, over every scene and
  seed run with it: runs, success rate, and mean ± standard deviation of each figure (time to
  goal over the successful runs only);
* ``plot_KEY.png`` for each swept key: success rate and tracking max (mean ± sd over scenes and
  seeds) against the key's values, one line per combination of the other keys; and
  ``heatmap.png`` when exactly two keys are swept (success rate and mean tracking max).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from simbackend.sweep.runner import RunRecord

__all__ = ["FIGURES", "summarise", "summary_markdown", "write_results"]

# (column, report path, scale): the figures of a run, cm for lengths.
FIGURES: tuple[tuple[str, tuple[str, ...], float], ...] = (
    ("te_mean_cm", ("tracking_error_m", "mean"), 100.0),
    ("te_p95_cm", ("tracking_error_m", "p95"), 100.0),
    ("te_max_cm", ("tracking_error_m", "max"), 100.0),
    ("ate_rmse_cm", ("slam_ate_m", "rmse"), 100.0),
    ("ate_max_cm", ("slam_ate_m", "max"), 100.0),
    ("pitch_p95_deg", ("head_pitch_deg", "p95"), 1.0),
    ("sim_time_s", ("sim_time_s",), 1.0),
    ("wall_time_s", ("wall_time_s",), 1.0),
    ("realtime_factor", ("realtime_factor",), 1.0),
)
SUMMARY_FIGURES = ("te_mean_cm", "te_p95_cm", "te_max_cm", "ate_rmse_cm")


def _dig(report: dict[str, Any] | None, path: Sequence[str]) -> float | None:
    node: Any = report
    for part in path:
        if not isinstance(node, dict):
            return None
        node = node.get(part)
    return float(node) if isinstance(node, int | float) and not isinstance(node, bool) else None


def run_row(rec: RunRecord, keys: Sequence[str]) -> dict[str, Any]:
    """A run as a row of ``results.csv``."""
    rep = rec.report
    row: dict[str, Any] = {"run_id": rec.run_id, "scene": rec.scene, "seed": rec.seed}
    for key in keys:
        row[key] = rec.params.get(key)
    row["status"] = rec.status
    row["success"] = bool(rep and rep.get("success"))
    row["goals"] = rep.get("goals") if rep else None
    row["reached_goals"] = rep.get("reached_goals") if rep else None
    row["collisions"] = rep.get("collisions") if rep else None
    for column, path, scale in FIGURES:
        v = _dig(rep, path)
        row[column] = None if v is None else round(v * scale, 4)
    row["attempts"] = rec.attempts
    row["host"] = rec.host
    row["error"] = rec.error or ""
    return row


def _mean_sd(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    m = sum(values) / len(values)
    if len(values) < 2:
        return m, 0.0
    return m, math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1))


def _order(value: Any) -> tuple[int, float, str]:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return (0, float(value), "")
    return (1, 0.0, str(value))


def summarise(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """One row per combination of the swept keys, sorted by the keys' values."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in keys), []).append(row)
    out = []
    for combo in sorted(groups, key=lambda c: tuple(_order(v) for v in c)):
        members = groups[combo]
        summary: dict[str, Any] = dict(zip(keys, combo, strict=True))
        summary["runs"] = len(members)
        summary["failed_runs"] = sum(1 for r in members if r["status"] != "ok")
        summary["success_rate"] = round(sum(1 for r in members if r["success"]) / len(members), 4)
        for fig in SUMMARY_FIGURES:
            m, sd = _mean_sd([r[fig] for r in members if r[fig] is not None])
            summary[f"{fig}_mean"] = None if m is None else round(m, 3)
            summary[f"{fig}_sd"] = None if sd is None else round(sd, 3)
        m, sd = _mean_sd([r["sim_time_s"] for r in members if r["success"] and r["sim_time_s"]])
        summary["time_to_goal_s_mean"] = None if m is None else round(m, 1)
        summary["time_to_goal_s_sd"] = None if sd is None else round(sd, 1)
        out.append(summary)
    return out


def summary_markdown(summary: Sequence[dict[str, Any]], keys: Sequence[str]) -> list[str]:
    """The summary as a Markdown table (mean ± sd over scenes and seeds)."""

    def pm(row: dict[str, Any], fig: str, digits: int = 2) -> str:
        m, sd = row[f"{fig}_mean"], row[f"{fig}_sd"]
        return "–" if m is None else f"{m:.{digits}f} ± {sd:.{digits}f}"

    head = [
        *keys,
        "runs",
        "success",
        "cross-track mean (cm)",
        "p95 (cm)",
        "max (cm)",
        "SLAM ATE rmse (cm)",
        "time to goal (s)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in summary:
        cells = [str(row[k]) for k in keys] + [
            str(row["runs"]) + (f" ({row['failed_runs']} failed)" if row["failed_runs"] else ""),
            f"{100 * row['success_rate']:.0f} %",
            pm(row, "te_mean_cm"),
            pm(row, "te_p95_cm"),
            pm(row, "te_max_cm"),
            pm(row, "ate_rmse_cm"),
            pm(row, "time_to_goal_s", 0),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    if not rows:
        path.write_text("", encoding="utf-8")
        return
    with open(path, "w", encoding="utf-8", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def write_results(
    records: Sequence[RunRecord], keys: Sequence[str], out_dir: Path, *, plots: bool = True
) -> tuple[list[dict[str, Any]], list[Path]]:
    """Write the table, the summary and (with matplotlib) the plots; return the summary and
    the files written."""
    rows = [run_row(r, keys) for r in records]
    summary = summarise(rows, keys)
    written = [out_dir / "results.csv", out_dir / "summary.csv", out_dir / "summary.md"]
    _write_csv(written[0], rows)
    _write_csv(written[1], summary)
    written[2].write_text("\n".join(summary_markdown(summary, keys)) + "\n", encoding="utf-8")
    if plots and keys and summary:
        from simbackend.sweep.plots import plot_summary

        written += plot_summary(summary, keys, out_dir)
    return summary, written
