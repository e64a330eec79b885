"""Guidance and control: pure, synchronous laws with the time passed in.

- :mod:`~onboard.control.pipeline`: the control pipeline, steering -> gait -> roll guard ->
  head -> 16 joint targets, run by the navigator and the simulation harness
- :mod:`~onboard.control.gait`: the creeping gait (paper eq. 5) -> 16 joint targets
- :mod:`~onboard.control.los`: LOS guidance along a path (paper eq. 3-4)
- :mod:`~onboard.control.steering`: the incremental PD steering law (paper eq. 7-8)
- :mod:`~onboard.control.tracker`: LOS + PD in one step
- :mod:`~onboard.control.head`: neck-joint head stabilisation from the IMU
- :mod:`~onboard.control.target`: round-target detection and following (paper eq. 6)

Sign conventions: u > 0 turns left (counter-clockwise); heading errors are positive when the
goal is to the left; the mapping to the pybullet body's yaw joints lives in the gait.
"""
