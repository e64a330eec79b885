"""Running a sweep into a directory, resumably.

The directory (``--out``) holds, per sweep:

* ``runs/RUN_ID.json``: one finished run (its spec's parameters, status, attempts, the
  worker's host and the mission's report), written atomically (a temporary file, then a
  rename), so a sweep killed at any instant leaves whole files or none;
* ``journal.jsonl``: one line per run submitted to the executor and per outcome (the audit of
  what ran, and where a killed sweep stood);
* ``failures.jsonl``: every failed attempt, with its error;
* the results that :mod:`simbackend.sweep.results` writes at the end.

A sweep started again into the same directory skips every run whose file exists (the run's id
is a hash of its inputs, ``spec.py``), and removes temporary files a kill left behind. A run that
fails (its mission raised, or its worker died) is recorded and retried once; a second failure is
kept as a ``failed`` run with its error, and not retried on resume.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from simbackend.sweep.executors import Executor, Outcome
from simbackend.sweep.spec import RunSpec

__all__ = ["RunRecord", "SweepProgress", "load_records", "run_sweep"]

MAX_ATTEMPTS = 2


@dataclass(frozen=True, slots=True)
class RunRecord:
    """A finished run as kept in ``runs/RUN_ID.json``."""

    run_id: str
    scene: str
    seed: int
    params: dict[str, Any]
    status: str  # "ok" or "failed"
    attempts: int
    error: str | None
    host: str
    report: dict[str, Any] | None

    def to_json(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "scene": self.scene,
            "seed": self.seed,
            "params": self.params,
            "status": self.status,
            "attempts": self.attempts,
            "error": self.error,
            "host": self.host,
            "report": self.report,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunRecord:
        return cls(**{k: data[k] for k in cls.__slots__})


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_records(out_dir: Path) -> dict[str, RunRecord]:
    """The runs finished in ``out_dir`` by id (unreadable files are skipped: run again)."""
    records: dict[str, RunRecord] = {}
    runs = out_dir / "runs"
    if not runs.is_dir():
        return records
    for path in sorted(runs.glob("*.json")):
        try:
            rec = RunRecord.from_json(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError, KeyError, TypeError):
            continue
        records[rec.run_id] = rec
    return records


class SweepProgress:
    """Progress with an ETA: a tqdm bar on a terminal, else one line per finished run."""

    def __init__(self, total: int, done: int, stream: IO[str] | None = None) -> None:
        self.total = total
        self.done = done
        self._start_done = done
        self._t0 = time.monotonic()
        self._stream = stream if stream is not None else sys.stderr
        self._bar: Any = None
        if self._stream.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=done, file=self._stream, unit="run")

    def eta_s(self) -> float | None:
        ran = self.done - self._start_done
        if ran <= 0:
            return None
        return (time.monotonic() - self._t0) / ran * (self.total - self.done)

    def advance(self, label: str, status: str) -> None:
        self.done += 1
        if self._bar is not None:
            self._bar.set_postfix_str(f"{label}: {status}", refresh=False)
            self._bar.update(1)
            return
        eta = self.eta_s()
        eta_text = "" if eta is None else f", eta {_duration(eta)}"
        print(
            f"[{self.done}/{self.total}] {label}: {status}{eta_text}", file=self._stream, flush=True
        )

    def note(self, message: str) -> None:
        if self._bar is not None:
            self._bar.write(message, file=self._stream)
        else:
            print(f"  {message}", file=self._stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _status(record: RunRecord) -> str:
    rep = record.report
    if rep is None:
        return "FAILED: " + (record.error or "?").splitlines()[-1]
    if rep.get("success"):
        return "ok"
    return "mission failed" + (f" ({rep['reason']})" if rep.get("reason") else "")


def _duration(seconds: float) -> str:
    s = round(seconds)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def run_sweep(
    specs: Sequence[RunSpec],
    executor: Executor,
    out_dir: Path,
    *,
    progress: SweepProgress | None = None,
    on_record: Callable[[RunRecord], None] | None = None,
) -> dict[str, RunRecord]:
    """Run every spec not finished in ``out_dir``; return every run's record, old and new."""
    runs_dir = out_dir / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    for stale in runs_dir.glob(".*.tmp"):
        with contextlib.suppress(OSError):
            stale.unlink()
    records = load_records(out_dir)
    todo = [s for s in dict((s.run_id, s) for s in specs).values() if s.run_id not in records]
    attempts: dict[str, int] = {}
    journal = open(out_dir / "journal.jsonl", "a", encoding="utf-8")  # noqa: SIM115
    failures = open(out_dir / "failures.jsonl", "a", encoding="utf-8")  # noqa: SIM115

    def log(handle: IO[str], **entry: Any) -> None:
        handle.write(json.dumps({"t": round(time.time(), 3), **entry}) + "\n")
        handle.flush()

    def submitted(batch: Sequence[RunSpec]) -> None:
        for spec in batch:
            attempts[spec.run_id] = attempts.get(spec.run_id, 0) + 1
            log(
                journal,
                event="submit",
                run_id=spec.run_id,
                attempt=attempts[spec.run_id],
                executor=executor.name,
                label=spec.label(),
            )

    retry: list[RunSpec] = []

    def finished(spec: RunSpec, outcome: Outcome) -> None:
        n = attempts[spec.run_id]
        ok = outcome.report is not None
        log(
            journal,
            event="ok" if ok else "failed",
            run_id=spec.run_id,
            attempt=n,
            worker_died=outcome.worker_died,
        )
        if not ok:
            log(
                failures,
                run_id=spec.run_id,
                attempt=n,
                label=spec.label(),
                error=outcome.error,
                worker_died=outcome.worker_died,
            )
            if n < MAX_ATTEMPTS:
                retry.append(spec)
                if progress is not None:
                    progress.note(f"{spec.label()}: {outcome.error}; retrying")
                return
        record = RunRecord(
            run_id=spec.run_id,
            scene=spec.scene,
            seed=spec.seed,
            params=dict(spec.params),
            status="ok" if ok else "failed",
            attempts=n,
            error=outcome.error,
            host=outcome.host,
            report=outcome.report,
        )
        _write_atomic(
            runs_dir / f"{spec.run_id}.json", json.dumps(record.to_json(), indent=1) + "\n"
        )
        records[spec.run_id] = record
        if progress is not None:
            status = _status(record)
            progress.advance(spec.label(), status)
        if on_record is not None:
            on_record(record)

    try:
        batch = todo
        while batch:
            submitted(batch)
            executor.run(batch, finished)
            batch, retry[:] = list(retry), []
    finally:
        journal.close()
        failures.close()
    return records
