"""``snake-sim``: the whole mission in simulation.

::

    snake-sim run [SCENE] [--seed N] [--realtime] [--port P] [--token-file F]
                  [--time-limit S] [--report REPORT.json] [--plot PREFIX]
    snake-sim serve [SCENE] [--seed N] [--host H] [--port P] [--token-file F]
                    [--tls-cert PEM --tls-key PEM]
    snake-sim suite [SCENE ...] [--jobs N] [--seed N] [--out DIR] [--markdown]
    snake-sim sweep SWEEP.toml [--jobs N | --ray [ADDRESS]] [--out DIR] [--markdown]
                   [--no-plots] [--results-only]
    snake-sim scenes

``SCENE`` is a shipped scene name (``snake-sim scenes`` lists them) or a path to a scene file;
``run`` without one runs the default scene. ``serve`` runs a simulated robot paced to the wall
clock with nobody driving it (no goals sent): the dashboard and ``snake-host`` drive it. The
report format is in docs/report.md.
Errors are one line on stderr and exit status 2 (bad input) or 1 (the mission failed).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from protocol.cliargs import OneLineParser, bounded_int, finite_float

DEFAULT_SCENE = "open"
#: The longest --time-limit, simulated seconds (as a scene's time_limit_s).
MAX_TIME_LIMIT_S = 86_400.0


def _load(scene_arg: str) -> Any:
    from simbackend.scenes import load_scene

    return load_scene(scene_arg)


def _write_plots(prefix: str, result: Any, scene: Any) -> list[Path]:
    import numpy as np

    from simbackend.plots import plot_coverage, plot_map, plot_tracking_error

    rec = result.recording
    base = Path(prefix)
    paths = []
    curves = [p.curve for p in rec.planned]
    goals = [(g.x, g.y) for g in scene.goals] or [(x, y) for _, x, y in rec.frontiers]
    true_xy = np.array(rec.true_xy) if rec.true_xy else np.zeros((0, 2))
    slam_xy = np.array(rec.slam_est) if rec.slam_est else None
    rep = result.report
    te = rep["tracking_error_m"]
    title = (
        f"{scene.name}: {rep['reached_goals']}/{rep['goals']} goals, "
        f"tracking mean {100 * (te['mean'] or 0):.2f} cm"
    )
    exploration = rep.get("exploration")
    if exploration:
        title = (
            f"{scene.name}: coverage {100 * (exploration['coverage'] or 0):.1f} %, "
            f"map accuracy {100 * (exploration['map_accuracy'] or 0):.1f} %"
        )
        paths.append(
            plot_coverage(
                Path(f"{base}_coverage.png"),
                rec.coverage,
                title=f"{scene.name}: coverage of the reachable area over time",
            )
        )
    paths.append(
        plot_map(
            Path(f"{base}_map.png"),
            rec.final_view,
            planned=curves,
            true_xy=true_xy,
            slam_xy=slam_xy,
            goals=goals,
            title=title,
            goal_label="goal" if scene.goals else "frontier chosen",
        )
    )
    tr = rec.tracking
    paths.append(
        plot_tracking_error(
            Path(f"{base}_tracking.png"),
            np.array(tr.times_s),
            np.array(tr.errors_m),
            title=f"{scene.name}: cross-track error (true head vs the tracked path)",
        )
    )
    return paths


def summary_lines(rep: dict[str, Any]) -> list[str]:
    te = rep["tracking_error_m"]
    ate = rep["slam_ate_m"]

    def cm(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.2f} cm"

    lines = [
        f"scene {rep['scene']} seed {rep['seed']}: "
        + ("SUCCESS" if rep["success"] else "FAILED")
        + f", {rep['reached_goals']}/{rep['goals']} goals, {rep['collisions']} collisions",
        f"  tracking error  mean {cm(te['mean'])}  p95 {cm(te['p95'])}  max {cm(te['max'])}"
        if rep.get("tracking_samples", 1)
        else "  tracking error  none measured (no path was tracked)",
        f"  SLAM ATE        rmse {cm(ate['rmse'])}  max {cm(ate['max'])}",
        f"  head pitch p95  {rep['head_pitch_deg']['p95']:.2f} deg",
        f"  path {rep['path_length_m'] or 0:.2f} m planned, {rep['travelled_m'] or 0:.2f} m "
        f"travelled, {rep['replans']} replans"
        + (f", {rep['backups']} back-ups" if rep.get("backups") else "")
        + ", planning median "
        f"{1e3 * rep['planning_time_s']['median']:.1f} ms",
        f"  sim {rep['sim_time_s']:.1f} s in {rep['wall_time_s']:.1f} s wall "
        f"({rep['realtime_factor']}x real time)",
    ]
    follow = rep.get("follow")
    if follow:
        err = follow["standoff_error_m"]
        held = (
            f"error mean {cm(err['mean'])} max {cm(err['max'])}"
            if follow.get("samples", 1)
            else "never held"
        )
        lines.append(
            f"  following       stand-off {follow['standoff_m']:.2f} m, {held}, "
            f"{follow['target_contacts']} target contacts"
        )
    ex = rep.get("exploration")
    if ex:
        home = (
            f", home {'yes' if ex['came_home'] else 'NO'} ({ex['home_distance_m']:.2f} m)"
            if ex["return_home"] and ex["home_distance_m"] is not None
            else ""
        )
        t90 = "never" if ex["time_to_90_s"] is None else f"{ex['time_to_90_s']:.0f} s"
        lines.append(
            f"  exploration     coverage {100 * (ex['coverage'] or 0):.1f} %, map accuracy "
            f"{100 * (ex['map_accuracy'] or 0):.1f} %, 90 % at {t90}, done at "
            f"{ex['time_s'] if ex['time_s'] is not None else 'n/a'} s, "
            f"{ex['frontiers_chosen']} frontiers{home}"
        )
        if ex["done_reason"]:
            lines.append(f"  explorer        {ex['done_reason']}")
    if rep.get("reason"):
        lines.append(f"  reason: {rep['reason']}")
    return lines


def _scene_and_token(args: argparse.Namespace) -> Any:
    """The scene ``args.scene`` names and a sound ``--token-file``, or None once the problems
    are printed (one line each)."""
    from simbackend.scenes import SceneError

    try:
        scene = _load(args.scene)
    except (SceneError, OSError) as exc:
        _error(exc)
        return None
    if args.token_file is not None and os.path.lexists(args.token_file):
        # a file that does not exist yet is made with a fresh token (simbackend.mission)
        from onboard.config import token_file_problem

        problem = token_file_problem(args.token_file)
        if problem is not None:
            print(f"snake-sim: --token-file: {problem}", file=sys.stderr)
            return None
    return scene


def _cmd_run(args: argparse.Namespace) -> int:
    from simbackend.mission import MissionOptions, run_mission

    scene = _scene_and_token(args)
    if scene is None:
        return 2

    def progress(msg: str) -> None:
        print(msg, flush=True)

    opts = MissionOptions(
        seed=args.seed,
        realtime=args.realtime,
        port=args.port,
        token_file=args.token_file,
        time_limit_s=args.time_limit,
        progress=progress,
        record=args.record,
    )
    print(f"snake-sim: scene {scene.name}, seed {args.seed}, {len(scene.goals)} goal(s)")
    result = run_mission(scene, opts)
    for line in summary_lines(result.report):
        print(line)
    if args.report:
        out = Path(args.report)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result.report, indent=2) + "\n", encoding="utf-8")
        print(f"  report: {out}")
    if args.plot:
        for p in _write_plots(args.plot, result, scene):
            print(f"  plot: {p}")
    return 0 if result.report["success"] else 1


def _error(exc: BaseException) -> None:
    """A scene's problems, one a line, each naming the file and the key."""
    for line in str(exc).splitlines():
        print(f"snake-sim: {line}", file=sys.stderr)


def _cmd_serve(args: argparse.Namespace) -> int:
    from onboard.errors import ConfigError
    from simbackend.serve import ServeOptions, serve

    scene = _scene_and_token(args)
    if scene is None:
        return 2
    if (args.tls_cert is None) != (args.tls_key is None):
        print("snake-sim: --tls-cert and --tls-key go together", file=sys.stderr)
        return 2
    opts = ServeOptions(
        seed=args.seed,
        host=args.host,
        port=args.port,
        token_file=args.token_file,
        tls_cert_file=args.tls_cert,
        tls_key_file=args.tls_key,
    )
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        serve(scene, opts, say=lambda m: print(m, flush=True))
    except ConfigError as exc:
        _error(exc)
        return 2
    except OSError as exc:
        print(f"snake-sim: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    return 0


def _suite_job(scene_arg: str, seed: int, out_dir: str) -> dict[str, Any]:
    from simbackend.mission import MissionOptions, run_mission

    scene = _load(scene_arg)
    result = run_mission(scene, MissionOptions(seed=seed))
    rep = result.report
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{scene.name}.json").write_text(json.dumps(rep, indent=2) + "\n", encoding="utf-8")
    _write_plots(str(out / scene.name), result, scene)
    return rep


def _fmt(v: float | None, scale: float = 100.0, digits: int = 2) -> str:
    return "   n/a" if v is None else f"{v * scale:6.{digits}f}"


def suite_table(reports: Sequence[dict[str, Any]]) -> list[str]:
    head = (
        f"{'scene':<12} {'ok':<4} {'goals':>5} {'coll':>4} {'te mean':>7} {'te p95':>7} "
        f"{'te max':>7} {'ate rms':>7} {'pitch95':>7} {'sim s':>7} {'rtf':>5}"
    )
    lines = [head, "-" * len(head)]
    for r in reports:
        te, ate = r["tracking_error_m"], r["slam_ate_m"]
        lines.append(
            f"{r['scene']:<12} {'yes' if r['success'] else 'NO':<4} "
            f"{r['reached_goals']:>2}/{r['goals']:<2} {r['collisions']:>4} "
            f"{_fmt(te['mean']):>7} {_fmt(te['p95']):>7} {_fmt(te['max']):>7} "
            f"{_fmt(ate['rmse']):>7} {r['head_pitch_deg']['p95']:7.2f} "
            f"{r['sim_time_s']:7.1f} {r['realtime_factor'] or 0:5.1f}"
        )
    lines.append("(te = cross-track error, ate = SLAM ATE: cm; pitch95: deg; rtf: x real time)")
    return lines


def suite_markdown(reports: Sequence[dict[str, Any]]) -> list[str]:
    """The suite's figures as a Markdown table (the README's results table is this, pasted)."""

    def cm3(d: dict[str, float | None], keys: Sequence[str]) -> str:
        values = (d[k] for k in keys)
        return " / ".join("–" if v is None else f"{100 * v:.2f}" for v in values)

    lines = [
        "| scene | success | goals | collisions | cross-track mean / p95 / max (cm) "
        "| SLAM ATE rmse / max (cm) | head pitch p95 (°) | sim s | × real time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in reports:
        follow = r.get("follow")
        explored = r.get("exploration")
        if follow:
            goals = "–"
            track = "stand-off error " + cm3(follow["standoff_error_m"], ("mean", "p95", "max"))
        elif explored:
            goals = (
                f"explored: coverage {100 * (explored['coverage'] or 0):.1f} %, "
                f"map {100 * (explored['map_accuracy'] or 0):.1f} %"
            )
            track = cm3(r["tracking_error_m"], ("mean", "p95", "max"))
        else:
            goals = f"{r['reached_goals']}/{r['goals']}"
            track = cm3(r["tracking_error_m"], ("mean", "p95", "max"))
        lines.append(
            f"| {r['scene']} | {'yes' if r['success'] else 'no'} | {goals} | {r['collisions']} "
            f"| {track} | {cm3(r['slam_ate_m'], ('rmse', 'max'))} "
            f"| {r['head_pitch_deg']['p95']:.2f} | {r['sim_time_s']:.0f} "
            f"| {r['realtime_factor'] or 0:.2f} |"
        )
    return lines


def _cmd_suite(args: argparse.Namespace) -> int:
    from simbackend.scenes import SceneError, list_scenes

    scenes = list(args.scenes) or [s for s in list_scenes() if s != "unreachable"]
    for s in scenes:
        try:
            _load(s)
        except (SceneError, OSError) as exc:
            _error(exc)
            return 2
    jobs = max(1, args.jobs or (os.cpu_count() or 1))
    t0 = time.perf_counter()
    print(f"snake-sim suite: {len(scenes)} scenes on {jobs} process(es)", flush=True)
    reports: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_suite_job, s, args.seed, args.out) for s in scenes]
        for s, fut in zip(scenes, futures, strict=True):
            try:
                rep = fut.result()
            except Exception as exc:  # one scene's crash is reported, the suite goes on
                print(f"{s}: crashed: {exc}", file=sys.stderr)
                continue
            reports.append(rep)
            print(f"  {rep['scene']}: {'ok' if rep['success'] else 'FAILED'}", flush=True)
    for line in suite_markdown(reports) if args.markdown else suite_table(reports):
        print(line)
    print(f"wall time {time.perf_counter() - t0:.0f} s; reports and plots in {args.out}")
    ok = len(reports) == len(scenes) and all(r["success"] for r in reports)
    return 0 if ok else 1


def _cmd_sweep(args: argparse.Namespace) -> int:
    from simbackend.randomscenes import to_toml
    from simbackend.sweep.executors import Executor, LocalPool, RayExecutor
    from simbackend.sweep.results import summary_markdown, write_results
    from simbackend.sweep.runner import SweepProgress, load_records, run_sweep
    from simbackend.sweep.spec import SweepError, expand, load_sweep

    if args.jobs is not None and args.jobs < 1:
        print(f"snake-sim: --jobs must be at least 1, got {args.jobs}", file=sys.stderr)
        return 2
    try:
        sweep = load_sweep(args.sweep)
    except SweepError as exc:
        print(f"snake-sim: {exc}", file=sys.stderr)
        return 2
    specs = expand(sweep)
    out = Path(args.out) if args.out else Path("out") / "sweeps" / sweep.name
    out.mkdir(parents=True, exist_ok=True)
    scenes_dir = out / "scenes"
    for scene in sweep.scenes:
        if scene.name in sweep.generated:
            scenes_dir.mkdir(exist_ok=True)
            (scenes_dir / f"{scene.name}.toml").write_text(
                to_toml(scene.model_dump(mode="json", exclude_defaults=True)), encoding="utf-8"
            )
    ids = {s.run_id for s in specs}
    done = sum(1 for run_id in load_records(out) if run_id in ids)
    if args.results_only:
        finished = load_records(out)
        mine = [finished[s.run_id] for s in specs if s.run_id in finished]
        summary, written = write_results(mine, sweep.keys, out, plots=not args.no_plots)
        if args.markdown:
            for line in summary_markdown(summary, sweep.keys):
                print(line)
        print(
            f"{len(mine)} of {len(specs)} runs finished; results: "
            + ", ".join(str(p) for p in written)
        )
        return 0
    executor: Executor
    try:
        if args.ray is not None:
            executor = RayExecutor(args.jobs, None if args.ray == "local" else args.ray)
        else:
            executor = LocalPool(args.jobs or os.cpu_count() or 1)
    except (RuntimeError, ConnectionError, ValueError) as exc:
        print(f"snake-sim: {exc}", file=sys.stderr)
        return 2
    print(
        f"snake-sim sweep {sweep.name}: {len(specs)} runs ({len(sweep.scenes)} scenes x "
        f"{len(sweep.seeds)} seeds x {max(1, len(sweep.combinations))} combinations), "
        f"{done} already done, on {executor.name} with {executor.workers} worker(s); out {out}",
        flush=True,
    )
    progress = SweepProgress(total=len(specs), done=done)
    t0 = time.perf_counter()
    try:
        records = run_sweep(specs, executor, out, progress=progress)
    finally:
        progress.close()
        executor.close()
    wall = time.perf_counter() - t0
    ran = len(specs) - done
    mine = [records[s.run_id] for s in specs if s.run_id in records]
    summary, written = write_results(mine, sweep.keys, out, plots=not args.no_plots)
    if args.markdown:
        for line in summary_markdown(summary, sweep.keys):
            print(line)
    else:
        for row in summary:
            combo = ", ".join(f"{k}={row[k]}" for k in sweep.keys) or "all runs"
            te = row["te_max_cm_mean"]
            print(
                f"  {combo}: {row['runs']} runs, success {100 * row['success_rate']:.0f} %, "
                f"cross-track max {'n/a' if te is None else f'{te:.2f}'} cm (mean)"
            )
    rate = f", {3600 * ran / wall:.0f} missions/hour" if ran and wall > 0 else ""
    print(f"{ran} runs in {wall:.0f} s on {executor.workers} worker(s){rate}")
    print("results: " + ", ".join(str(p) for p in written))
    failed = [r for r in mine if r.status != "ok"]
    for rec in failed:
        print(
            f"snake-sim: run {rec.run_id} ({rec.scene} seed {rec.seed}) failed: {rec.error}",
            file=sys.stderr,
        )
    return 1 if failed or len(mine) < len(specs) else 0


def _cmd_scenes(_: argparse.Namespace) -> int:
    from simbackend.scenes import list_scenes, load_scene

    for name in list_scenes():
        sc = load_scene(name)
        w, h = sc.arena.size_m
        print(f"{name:<12} {len(sc.goals)} goal(s), arena {w} x {h} m")
    return 0


_seed = bounded_int(0, 2**32 - 1)  # numpy's seed range


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="snake-sim", description="the mission in simulation")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scene")
    run.add_argument("scene", nargs="?", default=DEFAULT_SCENE, help="scene name or file")
    run.add_argument("--seed", type=_seed, default=1)
    run.add_argument("--realtime", action="store_true", help="pace to the wall clock")
    run.add_argument("--port", type=bounded_int(0, 65535), default=0, help="uplink port (0: any)")
    run.add_argument(
        "--token-file",
        type=Path,
        default=None,
        help="made if missing; else mode 0600, tokens >= 16 chars",
    )
    run.add_argument(
        "--time-limit",
        type=finite_float(0.0, MAX_TIME_LIMIT_S, low_open=True, unit="s"),
        default=None,
        help="simulated seconds",
    )
    run.add_argument("--report", default=None, help="write the JSON report here")
    run.add_argument("--plot", default=None, help="write PREFIX_map.png, PREFIX_tracking.png")
    run.add_argument(
        "--record", type=Path, default=None, help="write the flight recording (MCAP) here"
    )
    run.set_defaults(func=_cmd_run)
    srv = sub.add_parser("serve", help="a simulated robot to drive (dashboard, snake-host)")
    srv.add_argument("scene", nargs="?", default=DEFAULT_SCENE, help="scene name or file")
    srv.add_argument("--seed", type=int, default=1)
    srv.add_argument("--host", default="127.0.0.1", help="listen address (0.0.0.0: every one)")
    srv.add_argument("--port", type=int, default=8765, help="uplink port (0: any free one)")
    srv.add_argument("--token-file", type=Path, default=None, help="made (mode 600) if missing")
    srv.add_argument("--tls-cert", type=Path, default=None, help="PEM certificate: wss/https")
    srv.add_argument("--tls-key", type=Path, default=None, help="PEM private key")
    srv.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    srv.set_defaults(func=_cmd_serve)
    suite = sub.add_parser("suite", help="run every shipped scene (or the ones given)")
    suite.add_argument("scenes", nargs="*")
    suite.add_argument("--jobs", type=bounded_int(1, 64), default=None)
    suite.add_argument("--seed", type=_seed, default=1)
    suite.add_argument("--out", default="out/suite")
    suite.add_argument(
        "--markdown", action="store_true", help="print the table as Markdown (for the README)"
    )
    suite.set_defaults(func=_cmd_suite)
    sweep = sub.add_parser("sweep", help="run scenes x seeds x parameters (docs/sweeps.md)")
    sweep.add_argument("sweep", help="the sweep file (TOML)")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument(
        "--jobs", type=bounded_int(1, 64), default=None, help="local worker processes"
    )
    where.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="run on Ray: a local instance, or the cluster at ADDRESS ('auto', 'ray://h:10001')",
    )
    sweep.add_argument("--out", default=None, help="results directory (out/sweeps/NAME)")
    sweep.add_argument("--markdown", action="store_true", help="print the summary as Markdown")
    sweep.add_argument("--no-plots", action="store_true", help="skip the plots")
    sweep.add_argument(
        "--results-only",
        action="store_true",
        help="write the results of the runs finished so far, run nothing",
    )
    sweep.set_defaults(func=_cmd_sweep)
    scenes = sub.add_parser("scenes", help="list the shipped scenes")
    scenes.set_defaults(func=_cmd_scenes)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        result: int = args.func(args)
    except KeyboardInterrupt:
        return 130
    return result


if __name__ == "__main__":
    sys.exit(main())
