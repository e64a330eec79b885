"""Every wire format the robot speaks: pure codecs, no I/O, no asyncio.

Modules::

    uplink    robot <-> host websocket messages (pydantic), map tile frames, JSON Schema
              (reference: docs/protocol-uplink.md; schema: protocol/uplink_schema.json)
    fpga      the FPGA USB bulk frames (joint targets, joint state, e-stop, ...)
    rplidar   the RPLIDAR serial protocol (requests, descriptors, scan nodes)
    imu       WIT-motion IMU 11-byte serial frames
    mapfile   ROS map_server PGM + YAML map files

Nothing here imports our other packages or an I/O library (checked by import-linter).
"""
