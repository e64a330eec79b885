"""``snake-sim``'s tables: the suite's figures as text and as Markdown."""

from __future__ import annotations

from typing import Any

from simbackend.cli import suite_markdown, suite_table


def _report(scene: str, **extra: Any) -> dict[str, Any]:
    rep: dict[str, Any] = {
        "scene": scene,
        "success": True,
        "reached_goals": 2,
        "goals": 2,
        "collisions": 0,
        "tracking_error_m": {"mean": 0.0034, "p95": 0.0101, "max": 0.0249},
        "slam_ate_m": {"rmse": 0.005, "max": 0.0772},
        "head_pitch_deg": {"p95": 0.78},
        "sim_time_s": 303.2,
        "realtime_factor": 5.49,
    }
    rep.update(extra)
    return rep


def test_markdown_rows_carry_every_figure_in_the_readme_units() -> None:
    lines = suite_markdown([_report("open")])
    assert lines[0].startswith("| scene | success | goals |")
    assert lines[1].count("|") == lines[0].count("|")
    assert lines[2] == (
        "| open | yes | 2/2 | 0 | 0.34 / 1.01 / 2.49 | 0.50 / 7.72 | 0.78 | 303 | 5.49 |"
    )


def test_markdown_shows_a_following_run_by_its_stand_off_error() -> None:
    follow = {
        "standoff_m": 0.7,
        "standoff_error_m": {"mean": 0.009, "p95": 0.0183, "max": None},
        "samples": 10,
        "target_contacts": 0,
    }
    row = suite_markdown([_report("target", goals=0, reached_goals=0, follow=follow)])[2]
    assert "| target | yes | – | 0 | stand-off error 0.90 / 1.83 / – |" in row


def test_text_table_has_a_row_per_report() -> None:
    lines = suite_table([_report("open"), _report("corridor", success=False)])
    assert len(lines) == 5
    assert "NO" in lines[3]
