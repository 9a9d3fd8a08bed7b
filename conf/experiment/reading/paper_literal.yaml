# @package _global_
# Reading "paper_literal" of the paper's open CartPole settings (sec. 4.1): today's defaults,
# written out. alpha = 1/16 (step of Q(s, a)), "16 10 x 10 tilings" as 16 4-D grids of 10 bins
# per dimension, the wide tile-coder box, Q0 = 0 (Alg. 1 line 2). Tile Q(lambda) only.
#   python -m introspective_dqn.train +experiment/reading=paper_literal ...
# The baseline calibration (docs/deviations.md, "Calibrating the baseline") compares it with
# conf/experiment/reading/calibrated.yaml; tests/test_experiments.py checks it equals the defaults.
agent:
  alpha: 0.0625
qfunction:
  layout: grid
  init: 0.0
env:
  tile_low: [-2.4, -3.0, -0.2095, -3.5]
  tile_high: [2.4, 3.0, 0.2095, 3.5]
