# gymnasium Acrobot-v1, one two-link pendulum per population member (introspective_dqn/envs/classic.py):
# -1 a step, 0 on the terminal step (tip above the bar); 500-step cap (truncation, bootstrapped).
# Tile layout for the 6-D observation: +experiment=acrobot_tile (docs/deviations.md).
defaults:
  - acrobot_schema
  - _self_
name: acrobot
max_steps: 500
# Box mapped by the tile coder (cos t1, sin t1, cos t2, sin t2, dt1, dt2): the observation space
# (velocities +-4 pi, +-9 pi); outside values are clipped.
tile_low: [-1.0, -1.0, -1.0, -1.0, -12.566370614359172, -28.274333882308138]
tile_high: [1.0, 1.0, 1.0, 1.0, 12.566370614359172, 28.274333882308138]
# Default per-dimension std of the raw-state Gaussian similarity (eq. 1): a tenth of each range.
sigma: [0.2, 0.2, 0.2, 0.2, 2.5132741228718345, 5.654866776461628]
# Pay the summed reward every K steps of an episode and at its end (0: off; envs/delay.py).
reward_delay: 0
