"""The recorder's configuration (the ``[recorder]`` section, docs/configuration.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class RecorderParams(BaseModel):
    """What the flight recorder writes, where, and how much disk it may take.

    Files go to ``directory`` (None: ``recordings/`` under the service's state directory),
    one MCAP file at a time, a new one after ``max_file_mb`` or ``max_file_age_s``; after
    each file the oldest recordings there are deleted until all of them take at most
    ``max_total_mb``. ``file`` instead writes exactly one file and never rotates or deletes
    (``snake-sim run --record``). Rates are per channel and bounded by their source's
    (``/scan``, ``/imu`` and ``/slam`` keep every message: the replay needs them all).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    directory: Path | None = None
    file: Path | None = Field(None, description="one file, no rotation (overrides directory)")
    max_file_mb: float = Field(
        64.0, gt=0.0, description="start a new file beyond this size (checked per chunk)"
    )
    max_file_age_s: float = Field(600.0, gt=0.0, description="start a new file after this long")
    max_total_mb: float = Field(
        2048.0, gt=0.0, description="the recordings directory's bound; oldest files go first"
    )
    chunk_s: float = Field(
        1.0, gt=0.0, le=60.0, description="close and flush a chunk this often: what a crash loses"
    )
    fsync: bool = Field(True, description="fsync the file after each chunk (power cuts)")
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    queue_messages: int = Field(
        4096, ge=16, description="messages waiting for the writer; beyond, new ones are dropped"
    )
    pose_rate_hz: float = Field(25.0, gt=0.0, description="/pose and /tf")
    joints_rate_hz: float = Field(25.0, gt=0.0, description="/joints")
    steering_rate_hz: float = Field(25.0, gt=0.0, description="/steering")
    status_rate_hz: float = Field(2.0, gt=0.0, description="/status")
    map_rate_hz: float = Field(1.0, gt=0.0, le=10.0, description="/map, on change")
    raw_devices: bool = Field(
        False,
        description="also the devices' bytes both ways with their receive times (/raw/lidar, "
        "/raw/imu, /raw/fpga), so the drivers can be replayed",
    )
    scan_exact: bool = Field(
        True, description="each /scan carries the exact beams (angles, times) the replay needs"
    )
