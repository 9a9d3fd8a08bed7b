# @package _global_
# Tile-coder box "tight": x and theta at the termination thresholds as in "wide", but
# x_dot +-2 and theta_dot +-2.5, the velocities a balancing (or failing) agent visits: all of
# the scripted demos' states (|x_dot| <= 1.88, |theta_dot| <= 1.42) and of 300 random-policy
# episodes' x_dot (<= 1.96); random-policy |theta_dot| > 2.5 only in the last steps before the
# pole falls. Finer velocity tiles: 0.4 and 0.5 wide instead of 0.6 and 0.7.
# From the baseline calibration (docs/deviations.md, "Calibrating the baseline").
env:
  tile_low: [-2.4, -2.0, -0.2095, -2.5]
  tile_high: [2.4, 2.0, 0.2095, 2.5]
