"""The flight recorder: the service's state as MCAP files that Foxglove opens (docs/recording.md).

::

    RecorderParams                      the ``[recorder]`` configuration section
    Recorder                            the bounded queue and the writer thread (writer.py)
    ServiceRecorder                     what the service's loops hand over, at which rate (hook.py)
    open_service_recorder(service, ...) the service's recorder, started; None when disabled
    read_messages(path) -> Recording    every complete message of a file, cut or whole (reader.py)
"""

from __future__ import annotations

from pathlib import Path as FsPath

from onboard.recorder.hook import RecordedService, ServiceRecorder, recording_directory
from onboard.recorder.params import RecorderParams
from onboard.recorder.reader import RecordedMessage, Recording, read_messages
from onboard.recorder.writer import Recorder

METADATA_NAME = "snake-onboard"  # the metadata record holding the service's configuration

__all__ = [
    "RecordedMessage",
    "RecordedService",
    "Recorder",
    "RecorderParams",
    "Recording",
    "ServiceRecorder",
    "open_service_recorder",
    "read_messages",
]


def open_service_recorder(
    service: RecordedService,
    params: RecorderParams,
    state_directory: FsPath,
    *,
    robot_name: str,
    config_json: str,
) -> ServiceRecorder | None:
    """The service's recorder per ``params`` (its configuration's ``[recorder]``), its thread
    started (None: disabled). ``config_json`` is the whole configuration, kept in the file's
    metadata beside ``robot_name`` for the replay."""
    if not params.enabled:
        return None
    directory = recording_directory(params, state_directory)
    metadata = {
        METADATA_NAME: {
            "robot_name": robot_name,
            "config": config_json,
        }
    }
    recorder = Recorder(params, directory, metadata)
    recorder.start()
    hook = ServiceRecorder(params, recorder, service)
    if params.raw_devices:
        hook.tap_devices()
    return hook
