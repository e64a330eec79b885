"""Missions per hour against workers: the local pool beside Ray, in the same run.

A small sweep (one scene, ``--runs`` seeds, each mission cut at ``--time-limit`` simulated
seconds) runs on the local pool and on a local Ray instance with 1 and 2 workers; each prints
its wall time, missions per hour and simulated seconds per wall second. Ray's figure includes
its own start (``ray.init``) as a user's sweep does::

    .venv/bin/python -m bench.sweep --runs 4 --time-limit 30
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from simbackend.sweep.executors import Executor, LocalPool, RayExecutor
from simbackend.sweep.runner import run_sweep
from simbackend.sweep.spec import RunSpec, expand, parse_sweep


def _measure(make: str, workers: int, specs: list[RunSpec], out: Path) -> tuple[float, float]:
    t0 = time.perf_counter()
    executor: Executor = LocalPool(workers) if make == "local" else RayExecutor(workers)
    try:
        records = run_sweep(specs, executor, out)
    finally:
        executor.close()
    wall = time.perf_counter() - t0
    sim = sum((r.report or {}).get("sim_time_s", 0.0) for r in records.values())
    return wall, sim


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="open")
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--workers", default="1,2")
    args = ap.parse_args(argv)
    sweep = parse_sweep(
        {
            "scenes": [args.scene],
            "seeds": list(range(1, args.runs + 1)),
            "time_limit_s": args.time_limit,
        },
        source="bench",
    )
    specs = expand(sweep)
    print(f"{len(specs)} missions of {args.scene}, {args.time_limit:.0f} simulated s each")
    print(f"{'executor':<8} {'workers':>7} {'wall s':>7} {'missions/h':>10} {'sim s/wall s':>12}")
    for workers in (int(w) for w in args.workers.split(",")):
        for make in ("local", "ray"):
            with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
                wall, sim = _measure(make, workers, specs, Path(tmp))
            print(
                f"{make:<8} {workers:>7} {wall:7.1f} {3600 * len(specs) / wall:10.0f} "
                f"{sim / wall:12.2f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
