"""``snake-sim sweep``: the sweep file, both executors, resuming, retries and the results."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from simbackend.randomscenes import generate
from simbackend.sweep import executors
from simbackend.sweep.executors import LocalPool
from simbackend.sweep.results import write_results
from simbackend.sweep.runner import load_records, run_sweep
from simbackend.sweep.spec import RunSpec, SweepError, expand, load_sweep, parse_sweep

# Short missions: the rig starts, the robot plans and creeps; every figure is measured.
TINY = """
name = "tiny"
scenes = ["open"]
seeds = [1, 2]
time_limit_s = 6.0

[grid]
"gait.amplitude_deg" = [25.0, 30.0]
"arena.friction" = [0.9]
"""
WALL_FIGURES = ("wall_time_s", "realtime_factor", "planning_time_s")


def _write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _sim_figures(report: dict[str, Any]) -> dict[str, Any]:
    """Everything a run reports but what the wall clock measures."""
    return {k: v for k, v in report.items() if k not in WALL_FIGURES}


# -- the sweep file


def test_a_grid_expands_to_scenes_times_combinations_times_seeds(tmp_path: Path) -> None:
    sweep = load_sweep(_write(tmp_path, TINY))
    runs = expand(sweep)
    assert sweep.keys == ("gait.amplitude_deg", "arena.friction")
    assert len(runs) == sweep.run_count == 4
    assert {r.seed for r in runs} == {1, 2}
    by_amp = {dict(r.params)["gait.amplitude_deg"]: r for r in runs if r.seed == 1}
    assert by_amp[25.0].config_overrides == (("gait.amplitude_deg", 25.0),)
    assert by_amp[25.0].scene_table["arena"]["friction"] == 0.9
    assert len({r.run_id for r in runs}) == 4
    # The ids are a hash of what runs: the same file gives the same ids.
    assert [r.run_id for r in expand(load_sweep(_write(tmp_path, TINY, "b.toml")))] == [
        r.run_id for r in runs
    ]


def test_points_scene_paths_globs_and_random_scenes(tmp_path: Path) -> None:
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    shipped = Path(__file__).parents[2] / "bench" / "holdout"
    for name in ("uturn", "pillars"):
        (scenes / f"{name}.toml").write_text((shipped / f"{name}.toml").read_text())
    text = """
scenes = ["corridor", "scenes/*.toml"]
seeds = [3]
[random]
seeds = [2]
count = 2
[[points]]
"los.lookahead_m" = 0.8
"scene.arena.friction" = 0.6
[[points]]
"los.lookahead_m" = 1.2
"scene.arena.friction" = 1.0
"""
    sweep = load_sweep(_write(tmp_path, text))
    names = [s.name for s in sweep.scenes]
    assert names[:3] == ["corridor", "pillars", "uturn"]
    assert names[3:] == [s.name for _, s in generate(2, 2)]
    assert sweep.generated == tuple(names[3:])
    assert sweep.combinations == ((0.8, 0.6), (1.2, 1.0))
    runs = expand(sweep)
    assert len(runs) == 5 * 2
    assert {r.scene_table["arena"]["friction"] for r in runs} == {0.6, 1.0}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('scenes = ["open"]\n[grid]\n"gaitt.amplitude_deg" = [20]', "neither a scene key"),
        ('scenes = ["open"]\n[grid]\n"gait.amplitude_deg" = [-5]', "amplitude_deg"),
        ('scenes = ["open"]\n[grid]\n"arena.friction" = [99]', "arena.friction"),
        ('scenes = ["open"]\n[grid]\n"gait.amplitude_deg" = []', "at least one value"),
        ('scenes = ["nope"]', "no such scene"),
        ('scenes = ["none/*.toml"]', "matches no file"),
        ("scenes = []", "at least one scene"),
        ('scenes = ["open", "open"]', "named twice"),
        ('scenes = ["open"]\nseeds = []', "seeds"),
        ('scenes = ["open"]\ntime_limit_s = inf', "time_limit_s"),
        ('scenes = ["open"]\nbogus = 1', "bogus"),
        ('scenes = ["open"]\n[grid]\n"a.b" = [1]\n[[points]]\n"a.b" = 1', "not both"),
        (
            'scenes = ["open"]\n[[points]]\n"los.lookahead_m" = 1\n'
            '[[points]]\n"arena.friction" = 1',
            "missing",
        ),
        ('scenes = ["open"]\n[grid]\n"obstacles.9.radius" = [0.3]', "not an index"),
        ("scenes = [", "not valid TOML"),
    ],
)
def test_a_bad_sweep_file_is_one_line_naming_the_file(
    tmp_path: Path, text: str, message: str
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(SweepError) as err:
        load_sweep(path)
    first = str(err.value).splitlines()[0]
    assert str(path) in first or "sweep" in first
    assert message in str(err.value)


def test_unreadable_and_oversized_files(tmp_path: Path) -> None:
    with pytest.raises(SweepError, match="cannot read"):
        load_sweep(tmp_path / "missing.toml")
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (2 << 20))
    with pytest.raises(SweepError, match="at most"):
        load_sweep(big)
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'name = "sw\xffeep"\n')
    with pytest.raises(SweepError, match="UTF-8"):
        load_sweep(bad)
    with pytest.raises(SweepError, match="nested too deeply"):
        load_sweep(_write(tmp_path, "x = " + "[" * 100_000))


def test_the_cli_refuses_a_bad_file_with_one_line(tmp_path: Path) -> None:
    path = _write(tmp_path, 'scenes = ["open"]\n[grid]\n"gait.amplitude_deg" = [-5]\n')
    proc = subprocess.run(
        [sys.executable, "-m", "simbackend.cli", "sweep", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    # pybullet's C code prints its build time when imported; every other line is ours.
    lines = [x for x in proc.stderr.splitlines() if not x.startswith("pybullet build time")]
    assert len(lines) == 1
    assert lines[0].startswith("snake-sim: ") and "gait.amplitude_deg" in lines[0]


# -- running: both executors, resume, retry


@pytest.fixture(scope="module")
def tiny_local(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, Any]]]:
    out = tmp_path_factory.mktemp("local")
    sweep = load_sweep(_write(out, TINY))
    records = run_sweep(expand(sweep), LocalPool(2), out / "sweep")
    yield out / "sweep", {k: r.report for k, r in records.items()}


def test_the_local_pool_runs_every_mission(tiny_local: tuple[Path, dict[str, Any]]) -> None:
    out, reports = tiny_local
    assert len(reports) == 4
    for rep in reports.values():
        assert rep is not None
        assert rep["scene"] == "open"
        assert rep["sim_time_s"] >= 5.0
        assert rep["tracking_samples"] > 0
    journal = [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines()]
    assert sum(1 for e in journal if e["event"] == "submit") == 4
    assert sum(1 for e in journal if e["event"] == "ok") == 4


def test_ray_gives_the_same_reports_figure_for_figure(
    tiny_local: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    pytest.importorskip("ray", reason="Ray is the optional sweep extra")
    _, local = tiny_local
    sweep = load_sweep(_write(tmp_path, TINY))
    ray_exec = executors.RayExecutor(jobs=2)
    try:
        records = run_sweep(expand(sweep), ray_exec, tmp_path / "ray")
    finally:
        ray_exec.close()
    assert set(records) == set(local)
    for run_id, rec in records.items():
        assert rec.status == "ok"
        assert rec.report is not None
        assert _sim_figures(rec.report) == _sim_figures(local[run_id])


def test_a_finished_sweep_resumes_with_nothing_to_do_and_mends_what_is_missing(
    tiny_local: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    out, local = tiny_local
    copy = tmp_path / "copy"
    (copy / "runs").mkdir(parents=True)
    for path in (out / "runs").glob("*.json"):
        (copy / "runs" / path.name).write_text(path.read_text())
    victim = sorted((copy / "runs").glob("*.json"))[0]
    victim.unlink()
    (copy / "runs" / f".{victim.name}.tmp").write_text('{"half": ')  # a kill mid-write
    sweep = load_sweep(_write(tmp_path, TINY))
    records = run_sweep(expand(sweep), LocalPool(1), copy)
    journal = [json.loads(x) for x in (copy / "journal.jsonl").read_text().splitlines()]
    assert [e["run_id"] for e in journal if e["event"] == "submit"] == [victim.stem]
    assert not list((copy / "runs").glob(".*.tmp"))
    assert {k: _sim_figures(r.report or {}) for k, r in records.items()} == {
        k: _sim_figures(v) for k, v in local.items()
    }


def _die_once(marker: Path) -> Any:
    def run(spec_json: dict[str, Any]) -> dict[str, Any]:
        if not marker.exists():
            marker.write_text("died")
            os._exit(9)  # as a segfault or the OOM killer would end the worker
        return {"scene": spec_json["scene"], "success": True, "seed": spec_json["seed"]}

    return run


def test_a_run_whose_worker_dies_is_recorded_and_retried_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(executors, "execute_run", _die_once(tmp_path / "marker"))
    sweep = parse_sweep({"scenes": ["open"], "seeds": [1]}, source="one")
    records = run_sweep(expand(sweep), LocalPool(1), tmp_path / "out")
    (rec,) = records.values()
    assert rec.status == "ok" and rec.attempts == 2
    failures = [
        json.loads(x) for x in (tmp_path / "out" / "failures.jsonl").read_text().splitlines()
    ]
    assert len(failures) == 1 and failures[0]["worker_died"]
    assert "exit status 9" in failures[0]["error"]


def test_a_run_that_fails_twice_is_kept_as_failed_and_not_retried_on_resume(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(spec_json: dict[str, Any]) -> dict[str, Any]:
        raise RuntimeError("the mission broke")

    monkeypatch.setattr(executors, "execute_run", broken)
    sweep = parse_sweep({"scenes": ["open"], "seeds": [1, 2]}, source="two")
    out = tmp_path / "out"
    records = run_sweep(expand(sweep), LocalPool(2), out)
    assert all(r.status == "failed" and r.attempts == 2 for r in records.values())
    assert all("the mission broke" in (r.error or "") for r in records.values())
    seen: list[RunSpec] = []

    class Recorder(LocalPool):
        def run(self, specs: Any, on_outcome: Any) -> None:
            seen.extend(specs)

    run_sweep(expand(sweep), Recorder(1), out)
    assert seen == []


def test_a_killed_sweep_resumes_without_repeating_finished_runs(tmp_path: Path) -> None:
    text = TINY.replace("seeds = [1, 2]", "seeds = [1, 2, 3]")
    path = _write(tmp_path, text)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "simbackend.cli",
        "sweep",
        str(path),
        "--jobs",
        "1",
        "--out",
        str(out),
        "--no-plots",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 300  # a guard against a hang, not a measurement
        while not list((out / "runs").glob("*.json")) if (out / "runs").exists() else True:
            assert proc.poll() is None, "the sweep ended before it was killed"
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = {p.stem for p in (out / "runs").glob("*.json")}
    assert 1 <= len(before) < 6
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert done.returncode == 0  # every run gave its report (each mission hits its limit)
    assert "Traceback" not in done.stderr
    after = load_records(out)
    assert len(after) == 6 and all(r.status == "ok" for r in after.values())
    journal = [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines()]
    submits: dict[str, int] = {}
    for e in journal:
        if e["event"] == "submit":
            submits[e["run_id"]] = submits.get(e["run_id"], 0) + 1
    assert set(submits) == set(after)
    for run_id in before:
        assert submits[run_id] == 1  # finished before the kill: never submitted again


def test_results_table_summary_and_plots(
    tiny_local: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    out, _ = tiny_local
    records = list(load_records(out).values())
    keys = ("gait.amplitude_deg", "arena.friction")
    summary, written = write_results(records, keys, tmp_path)
    names = {p.name for p in written}
    assert {"results.csv", "summary.csv", "summary.md", "heatmap.png"} <= names
    assert {"plot_gait_amplitude_deg.png", "plot_arena_friction.png"} <= names
    with open(tmp_path / "results.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    assert {r["gait.amplitude_deg"] for r in rows} == {"25.0", "30.0"}
    assert all(float(r["te_max_cm"]) >= float(r["te_mean_cm"]) for r in rows)
    assert [(s["gait.amplitude_deg"], s["runs"]) for s in summary] == [(25.0, 2), (30.0, 2)]
    md = (tmp_path / "summary.md").read_text().splitlines()
    assert md[0].startswith("| gait.amplitude_deg | arena.friction | runs | success |")
    assert len(md) == 4


def test_results_only_writes_what_has_finished_and_runs_nothing(
    tiny_local: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    out, _ = tiny_local
    copy = tmp_path / "partial"
    (copy / "runs").mkdir(parents=True)
    for path in sorted((out / "runs").glob("*.json"))[:3]:
        (copy / "runs" / path.name).write_text(path.read_text())
    sweep_file = _write(tmp_path, TINY)
    proc = subprocess.run(
        [sys.executable, "-m", "simbackend.cli", "sweep", str(sweep_file), "--out", str(copy),
         "--results-only", "--no-plots"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "3 of 4 runs finished" in proc.stdout
    assert not (copy / "journal.jsonl").exists()  # nothing was submitted
    with open(copy / "results.csv", encoding="utf-8") as f:
        assert len(list(csv.DictReader(f))) == 3
