"""Offline tools over recorded 2D LiDAR logs, run from the CLI, never by the service.

::

    logformats    readers of CARMEN and MINES (CoreSLAM) logs -> LogRecord (LaserScan, odometry)
    slam_replay   ``snake-onboard slam-replay``: the SLAM over a log at full speed, its map,
                  trajectory and timing
"""
