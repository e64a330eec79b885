"""Grid SLAM: Hector-style scan-to-map matching on a multi-resolution log-odds grid, with the IMU.

Public API (DESIGN §6; Bao et al. 2024 eq. 1-2):

- :class:`SlamParams` -- every tunable, frozen;
- :class:`HectorSlam` -- ``add_imu``, ``process_scan`` -> :class:`SlamUpdate`, ``pose``,
  ``occupancy_view``, ``changed_tiles`` -> [:class:`MapTile`], ``changed_blocks`` ->
  :class:`ChangedBlocks` (what the uplink sends), ``from_map`` /
  ``set_localisation_only`` for matching against a fixed, loaded map.

Pure and synchronous: no I/O, no clock; times arrive with the data.
"""

from onboard.slam.hector import HectorSlam, SlamUpdate
from onboard.slam.multimap import ChangedBlocks, MapTile
from onboard.slam.params import SlamParams

__all__ = ["ChangedBlocks", "HectorSlam", "MapTile", "SlamParams", "SlamUpdate"]
