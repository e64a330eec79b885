"""Where a sweep's runs execute: a local process pool, or Ray.

Both take :class:`~simbackend.sweep.spec.RunSpec` values and report one
:class:`Outcome` per run as it finishes, in completion order, through ``on_outcome``; neither
writes files (the runner in the driver process does, so a Ray cluster's workers need no shared
disk). A run that raises is an outcome with its error; a worker that dies under a run (a
segfault in the physics engine, the OOM killer, a lost node) is an outcome with
``worker_died``. Retrying is the runner's choice, not the executor's.

* :class:`LocalPool` forks one process per run, at most ``jobs`` at a time, and reads the
  run's report back through a pipe: a worker's death is seen as its exit status, and touches no
  other run (a ``concurrent.futures`` pool breaks as a whole when one worker dies).
* :class:`RayExecutor` submits each run as a Ray task of one CPU (``max_retries=0``: the
  runner retries) to a local instance (``address=None``: started here with ``jobs`` CPUs) or to
  a running cluster (``"auto"`` or ``"ray://host:10001"``). Ray is the optional ``sweep`` extra.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import socket
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from simbackend.sweep.spec import RunSpec

__all__ = ["Executor", "LocalPool", "Outcome", "RayExecutor", "execute_run"]


@dataclass(frozen=True, slots=True)
class Outcome:
    """What became of one run: its report, or why there is none."""

    report: dict[str, Any] | None
    error: str | None = None
    worker_died: bool = False
    host: str = ""


class Executor(Protocol):
    """Runs specs and reports each one's outcome as it finishes."""

    name: str
    workers: int

    def run(
        self, specs: Sequence[RunSpec], on_outcome: Callable[[RunSpec, Outcome], None]
    ) -> None: ...

    def close(self) -> None: ...


def execute_run(spec_json: dict[str, Any]) -> dict[str, Any]:
    """Run one mission in this process and return its report (docs/report.md). The spec
    travels as JSON so that any worker, local or on a cluster, rebuilds it the same way."""
    from simbackend.mission import MissionOptions, run_mission
    from simbackend.scenes import parse_scene

    spec = RunSpec.from_json(spec_json)
    scene = parse_scene(spec.scene_table, source=spec.scene)
    opts = MissionOptions(
        seed=spec.seed,
        time_limit_s=spec.time_limit_s,
        config_overrides=dict(spec.config_overrides),
    )
    return run_mission(scene, opts).report


def _child(spec_json: dict[str, Any], conn: multiprocessing.connection.Connection) -> None:
    try:
        conn.send(("ok", execute_run(spec_json)))
    except BaseException as exc:  # the run's failure is the outcome, not the worker's
        conn.send(("error", "".join(traceback.format_exception_only(type(exc), exc)).strip()))
    finally:
        conn.close()


class LocalPool:
    """At most ``jobs`` runs at a time, each in a process of its own."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs}")
        self.workers = jobs
        self._ctx = multiprocessing.get_context("fork")

    def run(self, specs: Sequence[RunSpec], on_outcome: Callable[[RunSpec, Outcome], None]) -> None:
        pending = list(reversed(specs))
        running: dict[Any, tuple[RunSpec, Any, multiprocessing.connection.Connection]] = {}
        host = socket.gethostname()
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    spec = pending.pop()
                    recv, send = self._ctx.Pipe(duplex=False)
                    proc = self._ctx.Process(
                        target=_child, args=(spec.to_json(), send), daemon=True
                    )
                    proc.start()
                    send.close()
                    running[proc.sentinel] = (spec, proc, recv)
                ready = multiprocessing.connection.wait(list(running))
                for sentinel in ready:
                    spec, proc, recv = running.pop(sentinel)
                    message = None
                    if recv.poll():
                        try:
                            message = recv.recv()
                        except (EOFError, OSError):
                            message = None
                    recv.close()
                    proc.join()
                    on_outcome(spec, _outcome(message, proc.exitcode, host))
        finally:
            for _, proc, recv in running.values():
                proc.kill()
                proc.join()
                recv.close()

    def close(self) -> None:
        pass


def _outcome(message: Any, exitcode: int | None, host: str) -> Outcome:
    if message is not None and message[0] == "ok":
        return Outcome(report=message[1], host=host)
    if message is not None:
        return Outcome(report=None, error=str(message[1]), host=host)
    return Outcome(
        report=None, error=f"worker died (exit status {exitcode})", worker_died=True, host=host
    )


def _ray_run(spec_json: dict[str, Any]) -> tuple[dict[str, Any], str]:
    return execute_run(spec_json), socket.gethostname()


class RayExecutor:
    """Runs on Ray: a local instance of ``jobs`` CPUs, or the cluster at ``address``."""

    name = "ray"

    def __init__(self, jobs: int | None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError(
                "Ray is not installed: pip install 'snake-onboard[sweep]' (or 'ray')"
            ) from None
        self._ray = ray
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "configure_logging": False,
        }
        if address is None:
            kwargs["num_cpus"] = jobs or os.cpu_count() or 1
            # Ray starts its workers at nice 15 so that its own daemons stay responsive; on a
            # machine doing anything else that halves a mission's speed. A local instance runs
            # them as the local pool does (a cluster keeps its own setting).
            os.environ.setdefault("RAY_worker_niceness", "0")
        else:
            kwargs["address"] = address
        # The workers import the project from where the driver does (a local instance) or
        # from their own install (a cluster: docs/sweeps.md).
        ray.init(**kwargs)
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_ray_run)

    def run(self, specs: Sequence[RunSpec], on_outcome: Callable[[RunSpec, Outcome], None]) -> None:
        ray = self._ray
        refs = {self._remote.remote(spec.to_json()): spec for spec in specs}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    spec = refs.pop(ref)
                    on_outcome(spec, self._collect(ref))
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)

    def _collect(self, ref: Any) -> Outcome:
        ray = self._ray
        try:
            report, host = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if getattr(exc, "cause", None) is not None else exc
            text = "".join(traceback.format_exception_only(type(cause), cause)).strip()
            return Outcome(report=None, error=text)
        except ray.exceptions.RayError as exc:  # the worker or its node died
            return Outcome(
                report=None, error=f"worker died: {type(exc).__name__}", worker_died=True
            )
        return Outcome(report=report, host=host)

    def close(self) -> None:
        self._ray.shutdown()
